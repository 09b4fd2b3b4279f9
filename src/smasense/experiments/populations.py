"""Wire populations: the virtual rig's truth drawn from tolerance bands (docs/populations.md,
docs/decisions.md D27).

A population is a list of draws, each on one preset key: a factor (``H`` times U[0.9, 1.1]),
an additive offset (``A_s_K`` plus a shift), a value (``gamma`` = U[5, 20]) or a model-form
switch (``delta_cv_in_theta`` true or false). ``draw(seed, wire)`` gives wire ``wire``
(1-based) as truth overrides in the scenario grammar of
:func:`smasense.experiments.scenario.parse_truth_override`; the same (seed, wire) gives the
same wire on every machine and thread count (its own ``numpy.random.Generator`` from
``SeedSequence([seed, wire])``), and wire 7 does not change when more wires are drawn.

A new population is one :class:`Population` and :func:`register_population`.

>>> from smasense.experiments.populations import population
>>> dict(population("tolerance").draw(0, 7))["gamma"].startswith("=")
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..schema import close_match
from .scenario import offset_text, value_text

MAX_WIRES = 999


def _round(x: float) -> float:
    """Six significant digits: a drawn wire reads well in its scenario TOML."""
    return float(f"{x:.6g}")


@dataclass(frozen=True)
class Draw:
    """One key's distribution. ``kind``: "factor" (uniform in [lo, hi], or log-uniform with
    ``log``), "offset" (uniform additive), "value" (uniform value), "switch" (true with
    probability ``lo``), "shared-offset" (one offset for every key of ``keys``, plus an
    individual uniform offset of ±``hi``: the batch shift of the transformation
    temperatures)."""

    key: str
    kind: str
    lo: float
    hi: float
    log: bool = False
    keys: tuple[str, ...] = ()
    why: str = ""

    def sample(self, rng: np.random.Generator) -> list[tuple[str, object]]:
        if self.kind == "switch":
            return [(self.key, bool(rng.random() < self.lo))]
        if self.kind == "shared-offset":
            shift = rng.uniform(-self.lo, self.lo)
            return [(k, offset_text(_round(shift + rng.uniform(-self.hi, self.hi))))
                    for k in self.keys]
        if self.kind == "factor" and self.log:
            return [(self.key, float(np.exp(rng.uniform(np.log(self.lo), np.log(self.hi)))))]
        x = float(rng.uniform(self.lo, self.hi))
        if self.kind == "factor":
            return [(self.key, x)]
        if self.kind == "offset":
            return [(self.key, offset_text(_round(x)))]
        if self.kind == "value":
            return [(self.key, value_text(_round(x)))]
        raise ValueError(f"unknown draw kind {self.kind!r}")

    def band(self) -> str:
        """The distribution in words, for the docs and ``smasense cases``."""
        if self.kind == "switch":
            return f"true with probability {self.lo:g}"
        if self.kind == "shared-offset":
            return (f"{', '.join(self.keys)}: one shift U[-{self.lo:g}, {self.lo:g}] plus each "
                    f"U[-{self.hi:g}, {self.hi:g}]")
        law = "log-uniform" if self.log else "uniform"
        what = {"factor": "factor", "offset": "offset", "value": "value"}[self.kind]
        return f"{what} {law} in [{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class Population:
    name: str
    system: str
    description: str
    draws: tuple[Draw, ...]
    source: str = ""

    def draw(self, seed: int, wire: int) -> tuple[tuple[str, object], ...]:
        """Wire ``wire`` (1..MAX_WIRES) of the population drawn with ``seed``: truth overrides."""
        if not 1 <= wire <= MAX_WIRES:
            raise InputError("population", f"W{wire:02d}",
                             f"wires are numbered 1 to {MAX_WIRES}")
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(wire)]))
        out: list[tuple[str, object]] = []
        for d in self.draws:
            out += d.sample(rng)
        return tuple(out)


_POPULATIONS: dict[str, Population] = {}


def register_population(pop: Population) -> Population:
    _POPULATIONS[pop.name] = pop
    return pop


def population_names() -> tuple[str, ...]:
    return tuple(_POPULATIONS)


def population(name: str, where: str = "population") -> Population:
    if name not in _POPULATIONS:
        raise InputError(where, name, f"unknown population{close_match(name, _POPULATIONS)}; "
                         f"valid: {', '.join(_POPULATIONS)}")
    return _POPULATIONS[name]


def default_population(system: str) -> Population:
    """The first population registered for a system."""
    from ..systems import system_spec

    name = system_spec(system).name
    for pop in _POPULATIONS.values():
        if pop.system == name:
            return pop
    raise InputError("population", name, "no population is registered for this system")


def wire_label(wire: int) -> str:
    return f"W{wire:02d}"


def parse_wire(label: str, where: str = "case") -> int:
    """``W07`` -> 7."""
    if len(label) < 2 or label[0] != "W" or not label[1:].isdigit():
        raise InputError(where, label,
                         "a population wire is named W01, W02, ... (W07/PH-L-natural)")
    wire = int(label[1:])
    if not 1 <= wire <= MAX_WIRES:
        raise InputError(where, label, f"wires are numbered 1 to {MAX_WIRES}")
    return wire


# -- the shipped populations (docs/populations.md gives the sources) -------------------------
# What a batch of NiTi actuator wire varies by, and what a rig built to a drawing varies by.
_MATERIAL = (
    Draw("transformation temperatures", "shared-offset", 5.0, 1.0,
         keys=("M_f_K", "M_s_K", "A_s_K", "A_f_K"),
         why="batch transformation temperatures, about ±5 K (datasheet A_s/A_f bands)"),
    Draw("C_A_Pa_per_K", "factor", 0.9, 1.1, why="stress influence coefficients ±10 %"),
    Draw("C_M_Pa_per_K", "factor", 0.9, 1.1),
    Draw("H", "factor", 0.9, 1.1, why="recoverable strain ±10 % (training, batch)"),
    Draw("E_A_Pa", "factor", 0.9, 1.1, why="moduli ±10 %"),
    Draw("E_M_Pa", "factor", 0.9, 1.1),
    Draw("gamma", "value", 5.0, 20.0, why="minor-loop exponent, not measured by datasheets"),
    Draw("delta_cv_in_theta", "switch", 0.5, 0.0, why="the Delta-C_v term of (3.23), D-open"),
    Draw("n1", "factor", 0.8, 1.25, log=True, why="smooth-hardening exponents, loop shape"),
    Draw("n2", "factor", 0.8, 1.25, log=True),
    Draw("n3", "factor", 0.8, 1.25, log=True),
    Draw("n4", "factor", 0.8, 1.25, log=True),
    Draw("calibration_stress_Pa", "value", 100e6, 200e6,
         why="where the phase diagram is met exactly: an open modelling choice"),
    Draw("h0_W_per_m2K", "factor", 0.8, 1.2, why="convection on the user's rig ±20 %"),
    Draw("h1_W_per_m2K3", "factor", 0.8, 1.2),
    Draw("rho_A0_ohm_m", "factor", 0.95, 1.05, why="resistivities ±5 % (resistance per length)"),
    Draw("rho_M0_ohm_m", "factor", 0.95, 1.05),
    Draw("rho_A1_ohm_m_per_K", "factor", 0.95, 1.05),
    Draw("rho_M1_ohm_m_per_K", "factor", 0.95, 1.05),
    Draw("wire_diameter_m", "factor", 0.975, 1.025, why="diameter ±2.5 % (drawn-wire tolerance)"),
)

register_population(Population(
    name="tolerance", system="v-wire",
    description="the Table 4.3 V-wire as a batch of real wires on rigs built to the drawing",
    draws=_MATERIAL + (
        Draw("spring_stiffness_N_per_m", "factor", 0.95, 1.05, why="bias spring ±5 %"),
        Draw("D1_m", "offset", -1e-3, 1e-3, why="geometry D1 ±1 mm"),
    ),
    source="docs/populations.md"))

register_population(Population(
    name="tolerance-manipulator", system="manipulator",
    description="the Ch. 5 manipulator's wire as a batch of real wires, the link built to "
                "its drawing",
    draws=_MATERIAL + (
        Draw("torsional_stiffness_N_m_per_rad", "factor", 0.95, 1.05, why="bias spring ±5 %"),
        Draw("payload_mass_kg", "factor", 0.98, 1.02, why="payload ±2 %"),
        Draw("damping_N_m_s_per_rad", "factor", 0.8, 1.2, why="joint friction ±20 %"),
        Draw("unstretched_wire_length_m", "offset", -1e-3, 1e-3, why="wire length ±1 mm"),
    ),
    source="docs/populations.md"))



def stroke_spread(case: str, population_name: str | None = None, wires: int = 60,
                  seed: int = 123) -> dict:
    """How the full stroke of a population's wires spreads against the nominal wire's.

    The full stroke of a run is the largest |x - x_0| of its true coordinate (δ, θ); each of
    ``wires`` wires of ``population_name`` (the system's default) runs ``case``, and its
    stroke is divided by that of the nominal preset without truth overrides. Returns the
    nominal stroke (SI unit of the coordinate), the ratios, their mean and std, and their
    RMS about 1 -- the relative error of the nominal stroke for a wire of the population,
    which is what the estimators' ``stroke_tolerance`` stands for (D28, D42). The default
    seed is not the one the robustness table is judged on.
    """
    from dataclasses import replace

    from ..systems import system_spec
    from .cases import case_scenario
    from .simulate import run_scenario

    if not 1 <= wires <= MAX_WIRES:
        raise InputError("stroke_spread", "wires", f"must be 1 to {MAX_WIRES}, got {wires}")
    nominal_scenario = replace(case_scenario(case), truth_overrides=())
    column = system_spec(nominal_scenario.system).coordinate.truth_column

    def stroke(scenario) -> float:
        x = run_scenario(scenario).frame[column].to_numpy(float)
        return float(np.max(np.abs(x - x[0])))

    nominal = stroke(nominal_scenario)
    ratios = np.array([stroke(case_scenario(f"{wire_label(w)}/{case}", population_name, seed))
                       for w in range(1, wires + 1)]) / nominal
    return {"case": case, "wires": wires, "seed": seed, "nominal": nominal,
            "ratios": ratios, "mean": float(ratios.mean()), "std": float(ratios.std()),
            "rms_about_1": float(np.sqrt(np.mean((ratios - 1.0) ** 2)))}
