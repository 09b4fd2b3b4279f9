"""Size limits that say why: the memory a request needs, estimated before allocating.

A request that would need more than half of this machine's memory (particles, samples of a
run, steps of a path, LSTM units, worker processes) is refused with the figure, e.g.
``--particles: 1000000000 particles need 650 GB (limit 12 GB, half of this machine's
memory)``, instead of failing later with a MemoryError or swapping the machine to a halt
(docs/decisions.md, D22).
"""

from __future__ import annotations

import math
import os

from .errors import InputError

# bytes per unit of each kind of request (measured orders of magnitude, rounded up)
BYTES_PER_PARTICLE = 700  # two state buffers (20 floats each), weights, noise, resampling
BYTES_PER_SIMULATION_STEP = 8 * 26  # the truth's state vector and the inputs of a step
BYTES_PER_SAMPLE = 8 * 40  # a run-file row and the estimate of a sample (columns, stats)
BYTES_PER_MATERIAL_STEP = 8 * 28  # states, tangents, drive and the CSV's frame
BYTES_PER_WORKER = 400 * 2**20  # a Python worker process with numpy, numba and pandas


def machine_memory() -> int:
    """Physical memory of this machine in bytes (4 GiB if it cannot be read)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


def memory_limit() -> int:
    """What one request may use: half of the machine's memory (``SMASENSE_MEMORY_LIMIT``,
    in bytes, overrides it)."""
    env = os.environ.get("SMASENSE_MEMORY_LIMIT")
    if env:
        try:
            value = float(env)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value >= 1):
            from .errors import InputError

            raise InputError("SMASENSE_MEMORY_LIMIT", env, "must be a positive number of bytes")
        return int(value)
    return machine_memory() // 2


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def require_memory(needed: float, source: str, field: str | None, what: str) -> None:
    """Refuse a request whose estimated memory exceeds the limit; ``what`` says what it is
    ("1000000000 particles")."""
    limit = memory_limit()
    if needed > limit:
        raise InputError(source, field, f"{what} need {format_bytes(needed)} (limit "
                         f"{format_bytes(limit)}, half of this machine's memory)")


def check_particles(n: int, source: str = "particles", field: str | None = None) -> None:
    require_memory(float(n) * BYTES_PER_PARTICLE, source, field, f"{n} particles")


def check_samples(n: float, source: str, field: str | None, what: str = "samples") -> None:
    require_memory(float(n) * BYTES_PER_SAMPLE, source, field, f"{n:.4g} {what}")


def check_workers(n: int, source: str = "workers") -> None:
    require_memory(float(n) * BYTES_PER_WORKER, source, None, f"{n} worker processes")


def lstm_bytes(hidden: int, layers: int, n_inputs: int, batch: int = 32,
               sequence: int = 440) -> float:
    """Training memory of the LSTM: weights with their gradients and Adam's two moments,
    and the activations of one batch kept for backpropagation (float32)."""
    weights = 4 * hidden * (n_inputs + hidden + 2) + 4 * hidden * (2 * hidden + 2) * (layers - 1)
    weights += hidden + 1
    activations = batch * sequence * hidden * layers * 12
    return 4.0 * (4 * weights + activations)
