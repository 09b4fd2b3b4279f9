"""Material updates per second along a long cyclic path, on one core.

Run:  python benchmarks/bench_material.py [--steps 1000000] [--repeat 5] [--against REV]
      [--instructions]

The path is a strain-controlled pseudoelastic cycle with nested minor loops at 295 K on the
Table 2.1 material (modified model, cosine hardening, exponential Y_f), repeated until it has
the requested number of steps; a stress-controlled thermal cycle on the Table 4.3 wire
(smooth hardening) is timed the same way. The compiled driver updates one material point
per step (no storage of the path). Reported: best of ``--repeat`` runs, in updates/s, and
the share of steps that transformed. Each path is also timed driven the other way: the
stress (strain) history the strain-driven (stress-driven) run went through, as the input of
a stress-driven (strain-driven) run, so that the two kinds of update compare on one path.

``--instructions``: instead of timing, valgrind's count of the instructions per update of
each of the four runs (each path driven each way, ``--steps`` 200000 by default), which is
the same in any hour: the figure to compare the two drives by on this machine, whose speed
varies by half between hours. Each count takes about a minute.

``--against REV``: the material kernels of git revision REV (``git show
REV:src/smasense/material/kernels.py``, compiled into a temporary directory) timed in the
same process, alternately with this tree's, best of ``--repeat`` each: on a machine whose
speed varies by half between hours, the ratio is the figure to trust.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from smasense.material import Material, piecewise_path, run_strain_path  # noqa: E402
from smasense.material import kernels as K  # noqa: E402


def strain_cycle(steps: int) -> tuple[np.ndarray, np.ndarray]:
    pts = [0.0, 0.09, 0.0, 0.05, 0.02, 0.07, 0.0, 0.04, 0.0]
    one = piecewise_path(pts, 250)
    reps = int(np.ceil(steps / one.size))
    drive = np.tile(one, reps)[:steps]
    return drive, np.full(steps, 295.0)


def thermal_cycle(steps: int, m: Material) -> tuple[np.ndarray, np.ndarray]:
    c = m.constants
    t = c.transformation_temperatures(150e6)
    pts = [t["M_f"] - 10, t["A_f"] + 10, 0.5 * (t["M_s"] + t["M_f"]), t["A_f"] + 10,
           t["M_f"] - 10]
    one = piecewise_path(pts, 250)
    reps = int(np.ceil(steps / one.size))
    temps = np.tile(one, reps)[:steps]
    return np.full(steps, 150e6), temps


def time_it(m: Material, s0, drive, temps, strain_driven: bool, repeat: int) -> float:
    K.count_cycle_updates(m.p, s0, drive[:10], temps[:10], strain_driven)  # compile
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        _, errors = K.count_cycle_updates(m.p, s0, drive, temps, strain_driven)
        best = min(best, time.perf_counter() - t0)
        assert errors == 0
    return drive.size / best


def kernels_at(rev: str):
    """The material kernels module of git revision ``rev``, importable on its own."""
    root = Path(__file__).resolve().parents[1]
    try:
        text = subprocess.run(["git", "show", f"{rev}:src/smasense/material/kernels.py"],
                              cwd=root, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        print(f"bench_material: --against {rev}: git has no src/smasense/material/kernels.py "
              f"at that revision", file=sys.stderr)
        sys.exit(2)
    path = Path(tempfile.mkdtemp(prefix="smasense-kernels-")) / "kernels_against.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("kernels_against", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compare(m: Material, s0, drive, temps, strain_driven: bool, repeat: int, other):
    """Updates/s of this tree's kernels and of ``other``'s, timed alternately."""
    best = {K: np.inf, other: np.inf}
    for mod in best:
        mod.count_cycle_updates(m.p, s0, drive[:10], temps[:10], strain_driven)  # compile
        assert mod.count_cycle_updates(m.p, s0, drive, temps, strain_driven)[1] == 0
    for _ in range(repeat):
        for mod in best:
            t0 = time.perf_counter()
            mod.count_cycle_updates(m.p, s0, drive, temps, strain_driven)
            best[mod] = min(best[mod], time.perf_counter() - t0)
    return drive.size / best[K], drive.size / best[other]


def transforming_share(m, s0, drive, temps, strain_driven) -> float:
    n = min(drive.size, 20000)
    _, branch, _, _ = K.run_path(m.p, s0, drive[:n], temps[:n], strain_driven)
    return float(np.mean(branch[1:] > 0))


def other_drive(m: Material, s0, drive, temps, strain_driven: bool):
    """(the run's states, the drive of the same path by the other variable: the stress
    (strain) history the strain-driven (stress-driven) run went through)."""
    states, _, _, n = K.run_path(m.p, s0, drive, temps, strain_driven)
    assert n == drive.size + 1
    return states, np.ascontiguousarray(states[1:, K.S_SIG] if strain_driven
                                        else states[1:, K.S_EPS])


def the_other_way(m: Material, s0, drive, temps, strain_driven: bool, repeat: int):
    """Updates/s on the same path driven by the other variable (the history the run went
    through), and the largest difference in ξ from the original run."""
    states, other = other_drive(m, s0, drive, temps, strain_driven)
    rate = time_it(m, s0, other, temps, not strain_driven, repeat)
    again = K.run_path(m.p, s0, other, temps, not strain_driven)[0]
    return rate, float(np.max(np.abs(again[:, K.S_XI] - states[:, K.S_XI])))


def report_other_way(result: tuple[float, float], strain_driven: bool) -> None:
    rate, dxi = result
    kind = "stress" if strain_driven else "strain"
    print(f"  the same path {kind}-driven: {rate / 1e6:.2f} M updates/s (ξ within {dxi:.1e})")


def report(rates: tuple[float, float], rev: str) -> None:
    here, there = rates
    print(f"  alternately: this tree {here / 1e6:.2f}, {rev} {there / 1e6:.2f} M updates/s "
          f"(ratio {here / there:.3f})")


# the four runs of --instructions: each path, driven as the benchmark drives it and the
# other way (by the history it went through)
RUNS = ("pseudoelastic strain-driven", "pseudoelastic stress-driven",
        "thermal stress-driven", "thermal strain-driven")


def run_inputs(name: str, steps: int):
    """(material, initial state, drive, temperatures, strain_driven) of one of ``RUNS``."""
    if name.startswith("pseudoelastic"):
        m = Material.from_preset("branco-table2.1", "modified", "cosine", "exponential")
        drive, temps = strain_cycle(steps)
        s0, strain_driven = m.initial_state(295.0), True
    else:
        m = Material.from_preset("wire-table4.3", "modified", "smooth", "exponential")
        drive, temps = thermal_cycle(steps, m)
        s0, strain_driven = m.initial_state(temps[0], xi=1.0, stress=150e6), False
    if name.endswith("strain-driven") != strain_driven:  # driven the other way
        drive = other_drive(m, s0, drive, temps, strain_driven)[1]
        strain_driven = not strain_driven
    return m, s0, drive, temps, strain_driven


def count_child(steps: int) -> None:
    """The workload valgrind runs: each of ``RUNS``, counted and dumped as a part."""
    from bench_instructions import counting

    for name in RUNS:
        m, s0, drive, temps, strain_driven = run_inputs(name, steps)
        K.count_cycle_updates(m.p, s0, drive[:10], temps[:10], strain_driven)  # (loaded)
        with counting(dump=name.replace(" ", "_")):
            K.count_cycle_updates(m.p, s0, drive, temps, strain_driven)


def count_instructions(steps: int) -> None:
    from bench_instructions import collected_parts

    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONHASHSEED="0")
    child = [sys.executable, __file__, "--count-child", "--steps", str(steps)]
    # the kernels compiled (or loaded) outside valgrind, where compiling takes seconds
    subprocess.run(child + ["--no-count"], env=env, check=True)
    parts = collected_parts(child, env, "bench_material")
    for name in RUNS:
        print(f"{name}: {parts[name.replace(' ', '_')] / steps:.0f} instructions per update "
              f"(valgrind, over {steps} updates)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None,
                    help="updates per run (default 1000000; 200000 with --instructions)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--against", metavar="REV", help="also time the kernels of git revision "
                    "REV, alternately with this tree's, and print the ratio")
    ap.add_argument("--instructions", action="store_true",
                    help="count the instructions per update under valgrind instead of timing")
    ap.add_argument("--count-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-count", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.steps is None:
        args.steps = 200_000 if args.instructions or args.count_child else 1_000_000
    if args.steps < 1000 or args.repeat < 1:
        ap.error("--steps must be >= 1000 and --repeat >= 1")
    if args.count_child:
        if args.no_count:  # (compile or load the kernels outside valgrind)
            for name in RUNS:
                m, s0, drive, temps, strain_driven = run_inputs(name, 1000)
                K.count_cycle_updates(m.p, s0, drive, temps, strain_driven)
        else:
            count_child(args.steps)
        return
    if args.instructions:
        for tool in ("valgrind", "callgrind_control"):
            if shutil.which(tool) is None:
                ap.error(f"{tool} is not installed (Debian: apt install valgrind)")
        if args.against:
            ap.error("--instructions counts this tree alone; --against times two trees")
        count_instructions(args.steps)
        return
    other = kernels_at(args.against) if args.against else None

    pe = Material.from_preset("branco-table2.1", "modified", "cosine", "exponential")
    drive, temps = strain_cycle(args.steps)
    s0 = pe.initial_state(295.0)
    rate = time_it(pe, s0, drive, temps, True, args.repeat)
    share = transforming_share(pe, s0, drive, temps, True)
    print(f"strain-driven pseudoelastic cycles (Table 2.1, cosine, exponential Y_f): "
          f"{rate / 1e6:.2f} M updates/s over {args.steps} steps ({share:.0%} transforming)")
    report_other_way(the_other_way(pe, s0, drive, temps, True, args.repeat), True)
    if other is not None:
        report(compare(pe, s0, drive, temps, True, args.repeat, other), args.against)

    wire = Material.from_preset("wire-table4.3", "modified", "smooth", "exponential")
    drive, temps = thermal_cycle(args.steps, wire)
    s0 = wire.initial_state(temps[0], xi=1.0, stress=150e6)
    rate = time_it(wire, s0, drive, temps, False, args.repeat)
    share = transforming_share(wire, s0, drive, temps, False)
    print(f"stress-driven thermal cycles at 150 MPa (Table 4.3, smooth, exponential Y_f): "
          f"{rate / 1e6:.2f} M updates/s over {args.steps} steps ({share:.0%} transforming)")
    report_other_way(the_other_way(wire, s0, drive, temps, False, args.repeat), False)
    if other is not None:
        report(compare(wire, s0, drive, temps, False, args.repeat, other), args.against)
    # sanity: the compiled driver and the stored path agree
    path = run_strain_path(pe, [0.0, 0.09, 0.0], 295.0, steps_per_segment=100)
    assert path.xi[-1] == 0.0


if __name__ == "__main__":
    main()
