"""One compiled version of every kernel (D32): what the first run on a machine costs.

numba compiles a function once per argument-type signature, and a literal argument (``True``,
a module constant) or a read-only array is a type of its own: one such call site compiled
the whole actuator model a second time, and the first ``smasense demo`` took 136 s instead
of about 60. The test compiles, in a fresh cache, what the demo runs -- the material paths,
a simulation, the EKF, UKF-h and PF-h on one and two threads -- and lists every kernel that
was compiled more than once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

FLOW = textwrap.dedent("""
    import importlib, json, pkgutil
    import numpy as np
    import smasense
    from smasense.material import Material, run_strain_path, run_stress_path
    from smasense.experiments import RunData, case_scenario, run_scenario
    from smasense.estimators import FilterModel, make_estimator

    m = Material.from_preset("wire-table4.3")
    run_strain_path(m, [0.0, 0.05, 0.0], 340.0, steps_per_segment=50)
    run_stress_path(m, [150e6, 150e6, 150e6], [300.0, 380.0, 300.0], steps_per_segment=50)
    full = run_scenario(case_scenario("PH-L-V-medium"))
    run = RunData(full.frame.iloc[:400].reset_index(drop=True), full.meta)
    model = FilterModel.from_rig(run.rig)
    for name, kw in [("ekf", {}), ("ukf-h", {}), ("pf-h", {"particles": 20, "threads": 1}),
                     ("pf-h", {"particles": 200, "threads": 2})]:
        make_estimator(name, model, seed=1, **kw).run(run)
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
