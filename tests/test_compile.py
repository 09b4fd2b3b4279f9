"""One compiled version of every kernel (D32): what the first run on a machine costs.

numba compiles a function once per argument-type signature, and a literal argument (``True``,
a module constant) or a read-only array is a type of its own: one such call site compiled
the whole actuator model a second time, and the first ``smasense demo`` took 136 s instead
of about 60. The test compiles, in a fresh cache, what the demo runs -- the warm-up of
``smasense compile``: the material paths, a simulation, the EKF, UKF-h and PF-h on one and
two threads -- and lists every kernel that was compiled more than once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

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


def test_every_kernel_is_compiled_once(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), NUMBA_NUM_THREADS="2")
    proc = subprocess.run([sys.executable, "-c", FLOW], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    twice = json.loads(proc.stdout.strip().splitlines()[-1])
    assert twice == {}, "compiled more than once (a literal or read-only argument?): " + \
        "; ".join(f"{k}: {v}" for k, v in twice.items())


def test_the_compile_command_reports_the_kernels_ready():
    from click.testing import CliRunner

    from smasense.cli import cli

    result = CliRunner().invoke(cli, ["compile"])
    assert result.exit_code == 0, result.output
    assert "kernels ready in" in result.output
