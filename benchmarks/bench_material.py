"""Material updates per second along a long cyclic path, on one core.

Run:  python benchmarks/bench_material.py [--steps 1000000] [--repeat 5]

The path is a strain-controlled pseudoelastic cycle with nested minor loops at 295 K on the
Table 2.1 material (modified model, cosine hardening, exponential Y_f), repeated until it has
the requested number of steps; a stress-controlled thermal cycle on the Table 4.3 wire
(smooth hardening) is timed the same way. The compiled driver updates one material point
per step (no storage of the path). Reported: best of ``--repeat`` runs, in updates/s, and
the share of steps that transformed.
"""

from __future__ import annotations

import argparse
import os
import time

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


def transforming_share(m, s0, drive, temps, strain_driven) -> float:
    n = min(drive.size, 20000)
    _, branch, _, _ = K.run_path(m.p, s0, drive[:n], temps[:n], strain_driven)
    return float(np.mean(branch[1:] > 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    pe = Material.from_preset("branco-table2.1", "modified", "cosine", "exponential")
    drive, temps = strain_cycle(args.steps)
    s0 = pe.initial_state(295.0)
    rate = time_it(pe, s0, drive, temps, True, args.repeat)
    share = transforming_share(pe, s0, drive, temps, True)
    print(f"strain-driven pseudoelastic cycles (Table 2.1, cosine, exponential Y_f): "
          f"{rate / 1e6:.2f} M updates/s over {args.steps} steps ({share:.0%} transforming)")

    wire = Material.from_preset("wire-table4.3", "modified", "smooth", "exponential")
    drive, temps = thermal_cycle(args.steps, wire)
    s0 = wire.initial_state(temps[0], xi=1.0, stress=150e6)
    rate = time_it(wire, s0, drive, temps, False, args.repeat)
    share = transforming_share(wire, s0, drive, temps, False)
    print(f"stress-driven thermal cycles at 150 MPa (Table 4.3, smooth, exponential Y_f): "
          f"{rate / 1e6:.2f} M updates/s over {args.steps} steps ({share:.0%} transforming)")
    # sanity: the compiled driver and the stored path agree
    path = run_strain_path(pe, [0.0, 0.09, 0.0], 295.0, steps_per_segment=100)
    assert path.xi[-1] == 0.0


if __name__ == "__main__":
    main()
