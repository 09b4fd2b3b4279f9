"""Mutation testing for smasense: does the suite catch plausible bugs?

    python tools/mutation.py planted                 # the bugs of docs/testing.md, one by one
    python tools/mutation.py auto material --sample 60 --seed 1 --jobs 2
    python tools/mutation.py auto systems estimators --sample 60
    python tools/mutation.py unreached estimators    # lines no test of the group reaches

``planted`` applies each hand-written bug of :data:`PLANTED` (the ones a review found the
suite let through) and runs the tests that should catch it; every one must fail.

``auto`` generates mutants of the physics and estimator modules from their syntax tree --
arithmetic operators swapped (+ -, * /), comparisons swapped or loosened (< <=, > >=, == !=),
``and``/``or`` swapped, a unary minus dropped, a term dropped (a + b -> a), a numeric
constant perturbed (x1.5; 0 -> 1; n -> n + 1) -- samples ``--sample`` of them per module
group with a seeded generator, and runs that group's tests against each with ``pytest -x``.
A mutant is killed when the tests fail (or time out, or error). The score per group and the
surviving mutants are printed and written to ``--report`` (Markdown).

``unreached`` runs a group's tests under coverage.py (``pip install coverage``) and lists the
lines of its files, outside compiled functions, that no test of the group reaches: a mutant
there survives whatever it does, so these are the gaps to close before a sample is drawn.
The compiled functions' lines are left out (coverage.py does not see inside numba's code;
the samples judge those).

Why not mutmut: its trampolines replace each function by a Python dispatcher, which numba's
``njit`` cannot compile. Here each worker owns a copy of the tree (``PYTHONPATH`` points the
tests at it) with a warm numba cache; a mutant's file and every module that compiles its
functions into its own (the dependents) lose their cache entries for that run only, so the
compiled code really is the mutant's, and the rest is loaded from the cache. Layout indices
(module-level integer constants in capitals) are not mutated: changing them breaks every
test at once and says nothing. The workers compile with ``NUMBA_BOUNDSCHECK=1``: a mutant
that indexes past an array (``q[7]`` for ``q[6]``) fails instead of reading stray memory.
"""

from __future__ import annotations

import argparse
import ast
import copy
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = "src/smasense"

GROUPS = {
    "material": {
        "files": ["material/kernels.py", "material/constants.py", "material/model.py",
                  "material/drivers.py"],
        "tests": ["tests/test_return_mapping.py", "tests/test_minor_loops.py",
                  "tests/test_calibration.py", "tests/test_material_contract.py"],
    },
    "systems": {
        "files": ["systems/coupled.py", "systems/vwire.py", "systems/manipulator.py",
                  "systems/actuator.py", "thermal.py"],
        "tests": ["tests/test_vwire.py", "tests/test_manipulator.py",
                  "tests/test_audits.py::test_latent_heat_of_the_reverse_transformation_from_first_principles",
                  "tests/test_audits.py::test_newmark_is_the_average_acceleration_rule",
                  "tests/test_audits.py::test_air_properties_against_tables",
                  "tests/test_audits.py::"
                  "test_forced_convection_is_the_churchill_bernstein_correlation",
                  "tests/test_audits.py::test_mixed_convection_slope_against_finite_differences",
                  "tests/test_audits.py::test_the_laser_reads_the_displacement_through_its_gain"],
    },
    "estimators": {
        "files": ["estimators/kalman.py", "estimators/gaussian.py", "estimators/particle.py",
                  "estimators/model.py", "estimators/base.py", "estimators/resampling.py",
                  "estimators/brinson.py", "estimators/polymap.py", "estimators/registry.py"],
        "tests": ["tests/test_estimators.py", "tests/test_audits.py", "tests/test_baselines.py",
                  "tests/test_robustness.py", "tests/test_estimator_contracts.py"],
    },
}
# modules whose compiled functions compile in those of another (numba's cache does not know)
DEPENDENTS = {
    "material/kernels.py": ["systems/coupled.py", "estimators/model.py",
                            "estimators/particle.py", "estimators/kalman.py",
                            "estimators/brinson.py"],
    "thermal.py": ["systems/coupled.py", "estimators/model.py", "estimators/particle.py",
                   "estimators/kalman.py", "estimators/brinson.py"],
    "systems/coupled.py": ["estimators/model.py", "estimators/particle.py",
                           "estimators/kalman.py", "estimators/brinson.py"],
    "estimators/model.py": ["estimators/particle.py", "estimators/kalman.py"],
}


@dataclass(frozen=True)
class Planted:
    name: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


PLANTED = [
    Planted("latent heat removed from the V-wire heat balance", "systems/actuator.py",
            'q[C.Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]',
            "q[C.Q_LATENT] = 0.0", ("tests/test_audits.py", "tests/test_vwire.py")),
    Planted("latent heat with its sign flipped where the constant is set", "systems/actuator.py",
            'q[C.Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]',
            'q[C.Q_LATENT] = -pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]',
            ("tests/test_audits.py", "tests/test_vwire.py")),
    Planted("latent heat per mass, not times the density (D4)", "systems/actuator.py",
            'q[C.Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0) * pre["density_kg_per_m3"]',
            'q[C.Q_LATENT] = pre.get("latent_heat_J_per_kg", 0.0)',
            ("tests/test_audits.py", "tests/test_vwire.py")),
    Planted("PF-h's importance correction for proposed fan starts dropped",
            "estimators/particle.py",
            "return math.exp(log_c), 1, prior[CP_LOG_W_START]",
            "return math.exp(log_c), 1, 0.0",
            ("tests/test_audits.py", "tests/test_estimators.py")),
    Planted("the UKF's covariance reduction halved", "estimators/gaussian.py",
            "P = P_pred - np.outer(gain, gain) * s",
            "P = P_pred - 0.5 * np.outer(gain, gain) * s",
            ("tests/test_audits.py", "tests/test_estimators.py")),
    Planted("the EKF's dR/dsigma Jacobian halved", "estimators/kalman.py",
            "hm[IS] = (r[2] - r[0]) / fd[1]",
            "hm[IS] = 0.5 * (r[2] - r[0]) / fd[1]",
            ("tests/test_audits.py", "tests/test_estimators.py")),
    Planted("a per-step memory leak in the particle filter", "estimators/particle.py",
            "        resampled = False\n        if ess < self._ess_min:",
            "        self.__dict__.setdefault('_trace', []).append(w.copy())\n"
            "        resampled = False\n        if ess < self._ess_min:",
            ("tests/test_audits.py", "tests/test_estimators.py")),
    Planted("Newmark beta = 1/6 instead of 1/4", "systems/coupled.py",
            "NEWMARK_BETA = 0.25", "NEWMARK_BETA = 1.0 / 6.0",
            ("tests/test_audits.py", "tests/test_manipulator.py")),
    Planted("the LSTM reads the run unfiltered and its laser", "estimators/lstm.py",
            "        run = run.without_truth()\n        self._check_run(run, source)\n"
            "        x = run_features(run, source)\n",
            "        self._check_run(run, source)\n        x = run_features(run, source)\n"
            "        if 'measured_delta_m' in run.frame:\n"
            "            x[:, 0] += run.frame['measured_delta_m'].to_numpy()\n",
            ("tests/test_audits.py",)),
    Planted("estimators see the laser (the view keeps every column)", "experiments/runfile.py",
            "        keep = [c for c in REQUIRED if c in self.frame.columns]",
            "        keep = [c for c in self.frame.columns if not c.startswith('true_')]",
            ("tests/test_audits.py", "tests/test_experiments.py")),
    Planted("PF-h without its companion EKF's injection", "estimators/particle.py",
            "self.injection_rate = (0.02 if estimate_h else 0.0)",
            "self.injection_rate = (0.0 if estimate_h else 0.0)",
            ("tests/test_estimators.py",)),
    Planted("the online step skips the divider channels' noise model", "estimators/base.py",
            "return sample_resistance_variance(m.r0, float(v_t), float(v_r), m.v_total_noise,\n"
            "                                          m.v_r0_noise) + self.model_noise_ohm**2",
            "return float(self.model_noise_ohm**2)",
            ("tests/test_estimators.py", "tests/test_audits.py")),
]


# -- the syntax-tree mutants ------------------------------------------------------------------
SWAP_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}
SWAP_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
            ast.Eq: ast.NotEq, ast.NotEq: ast.Eq}


@dataclass(frozen=True)
class Mutant:
    file: str
    line: int
    kind: str
    index: int  # which eligible node of the file, in walk order
    variant: int  # for nodes with more than one mutation
    before: str
    after: str


def _layout_statements(tree: ast.Module) -> set[ast.AST]:
    """Module-level ``NAME = ...`` in capitals with no float in it: layout indices and
    codes (``Q_D1 = Q_SYS + 1``, ``HARD_SMOOTH = 2``), whose every change breaks all tests."""
    out = set()
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and all(
                isinstance(t, ast.Name) and t.id.isupper() for t in stmt.targets):
            floats = any(isinstance(n, ast.Constant) and isinstance(n.value, float)
                         for n in ast.walk(stmt.value))
            if not floats:
                out.update(ast.walk(stmt))
    return out


def _skipped(node: ast.AST, parents: dict) -> bool:
    """Nodes inside messages: f-strings, raise statements, the errors' arguments."""
    p = node
    while p in parents:
        p = parents[p]
        if isinstance(p, ast.JoinedStr | ast.Raise):
            return True
        if isinstance(p, ast.Call) and isinstance(p.func, ast.Name) and p.func.id in (
                "InputError", "ParameterError", "SmasenseError", "ReturnMappingError"):
            return True
    return False


def _candidates(tree: ast.Module):
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    layout = _layout_statements(tree)
    out = []
    for i, node in enumerate(ast.walk(tree)):
        if node in layout or _skipped(node, parents):
            continue
        if isinstance(node, ast.BinOp) and type(node.op) in SWAP_BIN:
            out.append((i, node, "operator", 0))
            if isinstance(node.op, ast.Add | ast.Sub):
                out.append((i, node, "drop term", 1))
        elif isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in SWAP_CMP:
            out.append((i, node, "comparison", 0))
        elif isinstance(node, ast.BoolOp):
            out.append((i, node, "boolean", 0))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            out.append((i, node, "unary minus", 0))
        elif isinstance(node, ast.Constant) and type(node.value) in (int, float):
            out.append((i, node, "constant", 0))
    return out


def _mutate(node: ast.AST, variant: int) -> ast.AST:
    new = copy.deepcopy(node)
    if isinstance(new, ast.BinOp):
        if variant == 1:
            return new.left
        new.op = SWAP_BIN[type(new.op)]()
    elif isinstance(new, ast.Compare):
        new.ops = [SWAP_CMP[type(new.ops[0])]()]
    elif isinstance(new, ast.BoolOp):
        new.op = ast.Or() if isinstance(new.op, ast.And) else ast.And()
    elif isinstance(new, ast.UnaryOp):
        return new.operand
    elif isinstance(new, ast.Constant):
        v = new.value
        if isinstance(v, int):
            new.value = 1 if v == 0 else v + 1
        else:
            new.value = 1.0 if v == 0.0 else v * 1.5
    return new


def enumerate_mutants(rel: str, root: Path = ROOT) -> list[Mutant]:
    source = (root / SRC / rel).read_text()
    tree = ast.parse(source)
    out = []
    for i, node, kind, variant in _candidates(tree):
        before = ast.unparse(node)
        after = ast.unparse(_mutate(node, variant))
        if before != after:
            out.append(Mutant(rel, getattr(node, "lineno", 0), kind, i, variant, before, after))
    return out


def mutated_source(m: Mutant, root: Path = ROOT) -> str:
    tree = ast.parse((root / SRC / m.file).read_text())
    nodes = list(ast.walk(tree))
    target = nodes[m.index]
    parents = {c: p for p in nodes for c in ast.iter_child_nodes(p)}
    parent = parents[target]
    replacement = _mutate(target, m.variant)
    for name, value in ast.iter_fields(parent):
        if value is target:
            setattr(parent, name, replacement)
            break
        if isinstance(value, list) and any(v is target for v in value):
            setattr(parent, name, [replacement if v is target else v for v in value])
            break
    return ast.unparse(ast.fix_missing_locations(tree))


# -- workers: a copy of the tree each, with a warm numba cache ----------------------------------
class Worker:
    def __init__(self, root: Path):
        self.root = root

    @classmethod
    def make(cls, base: Path, k: int) -> Worker:
        root = base / f"w{k}"
        # refreshed on every run (a worker left by an earlier run holds old sources); its
        # numba cache stays, and numba itself drops the entries of a changed file
        shutil.copytree(ROOT, root, dirs_exist_ok=True, ignore=shutil.ignore_patterns(
            ".venv", ".git", "__pycache__", ".hypothesis", ".pytest_cache", "*.egg-info",
            "benchmarks"))
        return cls(root)

    def env(self) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(self.root / "src")
        env.pop("NUMBA_CACHE_DIR", None)
        # numba's own cache beside each file, whose entries run_mutant drops and restores
        # (not the folder named by the sources' digest, D51, which every mutant would change)
        env["SMASENSE_NUMBA_CACHE"] = "numba"
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        # an index past an array's end is a bug that compiled code does not check: with the
        # check, such a mutant raises IndexError instead of reading the memory beyond
        env["NUMBA_BOUNDSCHECK"] = "1"
        return env

    def pytest(self, tests, timeout: float) -> tuple[bool, float, str]:
        """(passed, seconds, last lines)."""
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                 "-o", "addopts=", *tests], cwd=self.root, env=self.env(), capture_output=True,
                text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return False, time.perf_counter() - t0, "timeout"
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-3:])
        return proc.returncode == 0, time.perf_counter() - t0, tail

    def cache_files(self, rel: str) -> list[Path]:
        folder = self.root / SRC / Path(rel).parent / "__pycache__"
        stem = Path(rel).stem
        return [p for p in folder.glob(f"{stem}.*") if p.suffix in (".nbi", ".nbc")]

    def run_mutant(self, rel: str, text: str, tests, timeout: float) -> tuple[bool, float, str]:
        """Apply ``text`` to ``rel`` (and drop the compiled code of it and its dependents
        for this run), run the tests, restore everything; returns the pytest result."""
        target = self.root / SRC / rel
        stash = Path(tempfile.mkdtemp(dir=self.root))
        shutil.copy2(target, stash / "source")
        moved = []
        for dep in [rel, *DEPENDENTS.get(rel, [])]:
            for p in self.cache_files(dep):
                dest = stash / f"{len(moved)}-{p.name}"
                shutil.move(p, dest)
                moved.append((p, dest))
        # compiled functions in the tests (njit helpers) link the code they call: their
        # cache must go too, or they would run the unmutated code
        for p in (self.root / "tests" / "__pycache__").glob("*.nb[ic]"):
            dest = stash / f"{len(moved)}-{p.name}"
            shutil.move(p, dest)
            moved.append((p, dest))
        try:
            target.write_text(text)
            return self.pytest(tests, timeout)
        finally:
            shutil.copy2(stash / "source", target)  # the original bytes and mtime
            for dep in [rel, *DEPENDENTS.get(rel, [])]:
                for p in self.cache_files(dep):  # what the mutant compiled
                    p.unlink()
            for p in (self.root / "tests" / "__pycache__").glob("*.nb[ic]"):
                p.unlink()
            for p, dest in moved:
                shutil.move(dest, p)
            shutil.rmtree(stash, ignore_errors=True)


def _workers(jobs: int, base: Path, tests) -> tuple[list[Worker], float]:
    workers = [Worker.make(base, k) for k in range(jobs)]
    with ThreadPoolExecutor(jobs) as pool:  # warm each worker's cache, check the baseline
        results = list(pool.map(lambda w: w.pytest(tests, 3600), workers))
    for ok, _, tail in results:
        if not ok:
            sys.exit(f"the unmutated tests fail:\n{tail}")
    again = workers[0].pytest(tests, 3600)  # with a warm cache
    return workers, again[1]


def run_planted(jobs: int, base: Path) -> list[tuple[Planted, bool, str]]:
    tests = sorted({t for p in PLANTED for t in p.tests})
    workers, _ = _workers(jobs, base, tests)
    free = list(workers)
    out = []

    def one(p: Planted):
        w = free.pop()
        try:
            source = (w.root / SRC / p.file).read_text()
            if p.old not in source:
                return p, False, "the planted bug's context is not in the source any more"
            ok, seconds, tail = w.run_mutant(p.file, source.replace(p.old, p.new, 1),
                                             p.tests, 1800)
            return p, not ok, f"{seconds:.0f} s; {tail.splitlines()[-1] if tail else ''}"
        finally:
            free.append(w)

    with ThreadPoolExecutor(jobs) as pool:
        for p, caught, note in pool.map(one, PLANTED):
            print(f"{'caught' if caught else 'MISSED'}: {p.name} ({note})", flush=True)
            out.append((p, caught, note))
    return out


def run_auto(groups, sample: int, seed: int, jobs: int, base: Path):
    rng = random.Random(seed)
    rows = []
    for g in groups:
        spec = GROUPS[g]
        workers, baseline = _workers(jobs, base, spec["tests"])
        # mutants of the workers' copy: the working tree may change while this runs
        mutants = [m for f in spec["files"] for m in enumerate_mutants(f, workers[0].root)]
        chosen = mutants if sample <= 0 or sample >= len(mutants) else rng.sample(mutants, sample)
        timeout = max(120.0, 6.0 * baseline) + 300.0  # a recompile, then the tests
        free = list(workers)
        print(f"{g}: {len(mutants)} mutants, {len(chosen)} sampled; tests {baseline:.0f} s "
              "with a warm cache", flush=True)

        def one(m: Mutant, free=free, tests=spec["tests"], timeout=timeout):
            w = free.pop()
            try:
                ok, seconds, _ = w.run_mutant(m.file, mutated_source(m, w.root), tests, timeout)
                return m, not ok, seconds
            finally:
                free.append(w)

        with ThreadPoolExecutor(jobs) as pool:
            for m, killed, seconds in pool.map(one, chosen):
                print(f"  {'killed ' if killed else 'SURVIVED'} {m.file}:{m.line} {m.kind}: "
                      f"{m.before} -> {m.after} ({seconds:.0f} s)", flush=True)
                rows.append((g, m, killed))
    return rows


def report(rows, path: Path | None, seed: int, sample: int) -> None:
    lines = [f"Mutation score (`python tools/mutation.py auto ... --sample {sample} "
             f"--seed {seed}`):", "", "| group | sampled | killed | score |",
             "| --- | --- | --- | --- |"]
    for g in dict.fromkeys(r[0] for r in rows):
        sub = [r for r in rows if r[0] == g]
        killed = sum(r[2] for r in sub)
        lines.append(f"| {g} | {len(sub)} | {killed} | {100 * killed / len(sub):.0f} % |")
    lines += ["", "Surviving mutants:", ""]
    for _, m, killed in rows:
        if not killed:
            lines.append(f"- `{m.file}:{m.line}` {m.kind}: `{m.before}` -> `{m.after}`")
    text = "\n".join(lines) + "\n"
    print(text)
    if path:
        path.write_text(text)


# -- unreached lines: where a mutant cannot be killed -----------------------------------------
def compiled_ranges(tree: ast.Module) -> list[tuple[int, int]]:
    """The line ranges of the functions numba compiles (a decorator naming ``jit``,
    ``njit`` or ``vectorize``), which coverage.py cannot trace."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef) and any(
                word in ast.unparse(d) for d in node.decorator_list
                for word in ("jit", "vectorize")):
            out.append((node.lineno, node.end_lineno))
    return out


def run_unreached(groups) -> dict[str, list[tuple[int, str]]] | None:
    """Per file of the groups: (line, text) of the statements outside compiled functions
    that the group's tests do not execute. None if coverage.py is not installed."""
    try:
        import coverage
    except ImportError:
        return None
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for g in groups:
            data = Path(tmp) / f"{g}.coverage"
            subprocess.run([sys.executable, "-m", "coverage", "run", f"--data-file={data}",
                            f"--source={SRC}", "-m", "pytest", "-q", "-p", "no:cacheprovider",
                            "-o", "addopts=", *GROUPS[g]["tests"]], cwd=ROOT, check=False)
            cov = coverage.Coverage(data_file=str(data))
            cov.load()
            for rel in GROUPS[g]["files"]:
                path = ROOT / SRC / rel
                text = path.read_text()
                ranges = compiled_ranges(ast.parse(text))
                lines = text.splitlines()
                missing = cov.analysis2(str(path))[3]
                out[rel] = [(n, lines[n - 1].strip()) for n in missing
                            if not any(a <= n <= b for a, b in ranges)]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    p_plant = sub.add_parser("planted", help="the hand-written bugs, each must be caught")
    p_auto = sub.add_parser("auto", help="generated mutants of module groups")
    p_auto.add_argument("groups", nargs="+", choices=sorted(GROUPS))
    p_auto.add_argument("--sample", type=int, default=60, help="mutants per group (0: all)")
    p_auto.add_argument("--seed", type=int, default=1)
    p_auto.add_argument("--report", type=Path, default=None)
    p_un = sub.add_parser("unreached", help="lines no test of the group reaches")
    p_un.add_argument("groups", nargs="+", choices=sorted(GROUPS))
    for p in (p_plant, p_auto):
        p.add_argument("--jobs", type=int, default=2)
        p.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir())
                       / "smasense-mutation")
    args = ap.parse_args(argv)
    if args.mode == "unreached":
        found = run_unreached(args.groups)
        if found is None:
            print("unreached needs coverage.py: pip install coverage", file=sys.stderr)
            return 2
        for rel, rows in found.items():
            print(f"{rel}: {len(rows)} lines outside compiled functions unreached")
            for n, line in rows:
                print(f"  {n}: {line[:100]}")
        return 0
    args.workdir.mkdir(parents=True, exist_ok=True)
    if args.mode == "planted":
        results = run_planted(args.jobs, args.workdir)
        missed = [p.name for p, caught, _ in results if not caught]
        print(f"{len(results) - len(missed)} of {len(results)} planted bugs caught")
        return 1 if missed else 0
    rows = run_auto(args.groups, args.sample, args.seed, args.jobs, args.workdir)
    report(rows, args.report, args.seed, args.sample)
    return 0


if __name__ == "__main__":
    sys.exit(main())
