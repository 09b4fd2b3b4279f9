"""One compiled version of every kernel (D32): what the first run on a machine costs.

numba compiles a function once per argument-type signature, and a literal argument (``True``,
a module constant) or a read-only array is a type of its own: one such call site compiled
the whole actuator model a second time, and the first ``smasense demo`` took 136 s instead
of about 60. The test compiles, in a fresh cache, what the demo runs -- the warm-up of
``smasense compile``: the material paths, a simulation, the EKF, UKF-h and PF-h on one and
two threads -- and lists every kernel that was compiled more than once. The compilation
starts in a subprocess when the test is collected (``tests/conftest.py``), so the suite's
other tests run beside it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap

import pytest

COMPILE_CHECK = pytest.StashKey[tuple]()

FLOW = textwrap.dedent("""
    import importlib, json, pkgutil
    import smasense
    from smasense.warmup import compile_kernels

    compile_kernels()
    twice = {}
    for info in pkgutil.walk_packages(smasense.__path__, "smasense."):
        try:
            mod = importlib.import_module(info.name)
        except Exception:
            continue
        for key, fn in vars(mod).items():
            if (hasattr(fn, "overloads") and hasattr(fn, "py_func")
                    and fn.py_func.__module__ == info.name and len(fn.overloads) > 1):
                twice[f"{info.name}.{key}"] = [str(s) for s in fn.overloads]
    print(json.dumps(twice))
""")


def start_in_background(config) -> None:
    """Start the fresh-cache compilation when the test is collected (conftest's hook): it
    takes about two minutes of one core, and runs beside the rest of the suite instead of
    in line with it."""
    cache = tempfile.mkdtemp(prefix="smasense-compile-")
    env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(cache, "cache"), NUMBA_NUM_THREADS="2")
    # files, not pipes: a full pipe would stall the child until the test reads it
    with open(os.path.join(cache, "out"), "w") as out, open(os.path.join(cache, "err"), "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", FLOW], env=env, stdout=out, stderr=err)
    config.stash[COMPILE_CHECK] = (proc, cache)


def stop_background(config) -> None:
    proc, cache = config.stash.get(COMPILE_CHECK, (None, None))
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)


def test_every_kernel_is_compiled_once(request):
    proc, cache = request.config.stash[COMPILE_CHECK]
    proc.wait(timeout=900)
    with open(os.path.join(cache, "out")) as out, open(os.path.join(cache, "err")) as err:
        stdout, stderr = out.read(), err.read()
    assert proc.returncode == 0, stderr[-2000:]
    twice = json.loads(stdout.strip().splitlines()[-1])
    assert twice == {}, "compiled more than once (a literal or read-only argument?): " + \
        "; ".join(f"{k}: {v}" for k, v in twice.items())


def test_the_compile_command_reports_the_kernels_ready():
    from click.testing import CliRunner

    from smasense.cli import cli

    result = CliRunner().invoke(cli, ["compile"])
    assert result.exit_code == 0, result.output
    assert "kernels ready in" in result.output


def _numba_inlined_functions():
    """(file, name, node) of every function compiled with ``inline="always"``."""
    import ast
    from pathlib import Path

    import smasense

    for path in sorted(Path(smasense.__file__).parent.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef):
                continue
            for dec in node.decorator_list:
                if isinstance(dec, ast.Call) and any(
                        kw.arg == "inline" and getattr(kw.value, "value", None) == "always"
                        for kw in dec.keywords):
                    yield path.name, node.name, node


def test_no_function_inlined_by_numba_has_a_loop():
    """D36: numba's own inlining copies a function's IR into every call site before type
    inference; a loop there is what made compiling slow (the material update's x**n loop,
    inlined into each hardening term, doubled the first run's compile time). Small
    straight-line helpers may be inlined; a function with a loop is left to LLVM."""
    import ast

    # the exceptions, measured: the walks' reflection sits on the particle loop, where
    # inlined it is 3 % faster, and it compiles into the particle kernels alone; the EKF's
    # time and measurement updates have one call site, the EKF step, where inlined they
    # are one library less to optimise (D39: the Kalman group 9 -> 7.6 s of compiling)
    allowed = {("particle.py", "_reflect"), ("kalman.py", "ekf_time_update"),
               ("kalman.py", "ekf_measurement")}
    inlined = list(_numba_inlined_functions())
    assert len(inlined) > 10  # the scan sees the kernels
    looping = [f"{file}:{name}" for file, name, node in inlined
               if (file, name) not in allowed
               and any(isinstance(n, (ast.For, ast.While)) for n in ast.walk(node))]
    assert looping == [], "inline='always' on a function with a loop (D36): " + \
        ", ".join(looping)


def test_the_per_step_kernels_run_without_reference_counting():
    """D40: the material update and the actuator step, and every compiled function they
    call, allocate nothing and are compiled without numba's reference counting; each array
    passed to one otherwise costs an atomic increment and decrement per call (PF-h's
    propagation kernel ran 13-20 % slower with it). D41: so do the filters' per-particle
    and per-point functions, whose scratch is the caller's; D64: and the EKF step and PF-h's
    one-core sample."""
    from smasense.estimators import kalman as KF
    from smasense.estimators import model as M
    from smasense.estimators import particle as PF
    from smasense.material import kernels as K
    from smasense.systems import coupled as W

    per_step = [K.material_update, K._solve_branch, K._loading_direction,
                K.finish_transformation, K._elastic_tangent, W.system_step, W._solve_coupled,
                W._solve_monolithic, W.kinematics, W.resistance, M.step_state, M.reconstruct,
                M.measured_resistance, PF.propagate_block,
                # D64: the EKF step and PF-h's one-core sample, which calls it
                KF.propagate_points, KF.resistance_points, KF._sandwich, KF.ekf_step,
                PF.weigh, PF.weighted_moments, PF.filter_sample]
    counted = [f.py_func.__name__ for f in per_step if f.targetoptions.get("_nrt", True)]
    assert counted == [], "compiled with reference counting (D40): " + ", ".join(counted)
