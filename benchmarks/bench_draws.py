"""What per-block random streams would buy PF-h: its draws per sample, made three ways.

Run:  python benchmarks/bench_draws.py [--particles 1000,5000] [--repeat 2000]

Issue 15 suggests per-block random streams so that the draws, too, run on every core. The
filter draws each sample's four standard normals and two uniforms per particle from its
``numpy.random.Generator`` before the propagation (D30). Timed here, per sample, best of
three passes of ``--repeat`` samples:

- numpy: ``Generator.standard_normal(out=)`` and ``Generator.random(out=)``, what the
  filter does (one core);
- compiled, one core: a counter-based generator (SplitMix64's mixer over the particle's
  index and draw number, keyed by one 64-bit integer from the filter's generator per
  sample), the normals by Box-Muller: every particle's draws then depend on its index
  alone, so any split of the particles over threads gives the same numbers;
- the same on every core numba may use (``prange`` over the particles).

The compiled streams are a measurement, not an option of the filter: D30 has what they
showed.
"""

from __future__ import annotations

import argparse
import math
import time

import numba
import numpy as np
from numba import njit, prange, uint64

NORMALS = 4  # PF-h's process noise per particle: T, σ, c, k_A
UNIFORMS = 2  # a fan switch and its c
DRAWS = 8  # counter slots per particle (NORMALS + UNIFORMS, rounded up)


@njit(inline="always")
def _mix(z):
    """SplitMix64's output function (Steele, Lea & Flood 2014)."""
    z = (z ^ (z >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> uint64(27))) * uint64(0x94D049BB133111EB)
    return z ^ (z >> uint64(31))


@njit(inline="always")
def _uniform(key, counter):
    """A uniform in [0, 1) from the key and a counter: 53 bits of the mixed value."""
    return (_mix(key + counter * uint64(0x9E3779B97F4A7C15)) >> uint64(11)) * (
        1.0 / 9007199254740992.0)


@njit(inline="always")
def _particle_draws(key, i, noise, uniforms):
    base = uint64(i) * uint64(DRAWS)
    for j in range(0, NORMALS, 2):  # Box-Muller: two normals from two uniforms
        a = _uniform(key, base + uint64(j))
        b = _uniform(key, base + uint64(j + 1))
        r = math.sqrt(-2.0 * math.log(1.0 - a))
        noise[i, j] = r * math.cos(2.0 * math.pi * b)
        noise[i, j + 1] = r * math.sin(2.0 * math.pi * b)
    for j in range(UNIFORMS):
        uniforms[i, j] = _uniform(key, base + uint64(NORMALS + j))


@njit
def counter_draws(key, noise, uniforms):
    for i in range(noise.shape[0]):
        _particle_draws(key, i, noise, uniforms)


@njit(parallel=True)
def counter_draws_parallel(key, noise, uniforms):
    for i in prange(noise.shape[0]):
        _particle_draws(key, i, noise, uniforms)


def per_sample_us(draw, repeat: int) -> float:
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            draw()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best * 1e6


def compare(n: int, rng: np.random.Generator, repeat: int) -> None:
    """Print the three ways' cost per sample at N = n, and a check of the compiled draws."""
    threads = numba.config.NUMBA_NUM_THREADS
    noise, uniforms = np.empty((n, NORMALS)), np.empty((n, UNIFORMS))
    counter_draws(uint64(1), noise, uniforms)  # compile
    counter_draws_parallel(uint64(1), noise, uniforms)
    ways = {
        "numpy (the filter's)": lambda: (rng.standard_normal(out=noise),
                                         rng.random(out=uniforms)),
        "counter-based, 1 core": lambda: counter_draws(
            uint64(rng.integers(2**63)), noise, uniforms),
        f"counter-based, {threads} threads": lambda: counter_draws_parallel(
            uint64(rng.integers(2**63)), noise, uniforms),
    }
    print(f"N = {n}: " + ", ".join(f"{label} {per_sample_us(draw, repeat):.1f} us"
                                   for label, draw in ways.items()) + " per sample")
    # the compiled normals are standard normals (a check of the benchmark itself)
    counter_draws(uint64(7), noise, uniforms)
    print(f"  counter-based normals: mean {noise.mean():+.3f}, std {noise.std():.3f}; "
          f"uniforms in [{uniforms.min():.3f}, {uniforms.max():.3f}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", default="1000,5000")
    ap.add_argument("--repeat", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    for n in [int(x) for x in args.particles.split(",")]:
        compare(n, rng, args.repeat)


if __name__ == "__main__":
    main()
