"""The study's forced-cooling test matrices as named cases (Tables 4.1, 4.2, 5.1, 5.2;
D9).

Names: ``PH-L-natural``, ``PC-L-natural`` and ``{PH,PC}-L-{I..IX}-{low,medium,high}``
(PH: the partial-heating protocol, PC: partial cooling, L: the linear V-wire system);
``PH-NL-natural``, ``PC-NL-natural``, ``{PH,PC}-NL-{I..VI}-{low,medium,high}`` (NL: the
non-linear rotary manipulator, with the triangular protocols of Fig. 5.11) and
``NP-natural``, the manipulator set up at θ0 = -5.8° for non-proportional loading
(Sec. 5.7.3).

Fan times are defined on the *natural* response of the same protocol (no fan), in the
first partial transformation (the first partial-heating triangle, or the first cooling
dip), on the system's coordinate (δ, or the link angle θ):

- I-III, **peak**: the fan starts at the displacement maximum of that triangle (PH) or the
  minimum of that dip (PC);
- IV-VI, **transient**: it starts when the displacement, on its way to that extreme, has
  covered half of the way from its value at the start of the window;
- VII-IX, **boundary**: it starts half-way in time between the transient and peak instants
  (the V-wire only; the manipulator's matrix has I-VI, Tables 5.1 and 5.2);
- within each group the fan runs 1 s, 3 s and 5 s (I, II, III; IV, V, VI; VII, VIII, IX),
  at the level of the name: low, medium, high = the fan at 4, 8, 12 V (860, 1778,
  2637 rpm).

Every case also carries the same few-percent truth overrides (``TRUTH_OVERRIDES``): the
virtual rig's wire is not exactly the nominal preset (h0 +5 %, h1 -6 %, ρ_A0 +3 %,
ρ_M0 +2.5 %), and estimators are only ever given the nominal one. Each case's default
noise seed is derived from its name.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..systems import all_systems, system_spec
from . import protocols
from .scenario import FAN_LEVELS, FanEvent, Scenario

ROMAN = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX")
GROUPS = {"peak": ROMAN[0:3], "transient": ROMAN[3:6], "boundary": ROMAN[6:9]}
DURATIONS_S = (1.0, 3.0, 5.0)
NP_CASE = "NP-natural"
NP_PRESET = "manipulator-np"
# The virtual wire is not the nominal one: natural convection a few percent off, and a
# resistance a few percent higher than nominal -- mostly a common factor (diameter and
# length tolerances, the batch's resistivity), with the two phases' ratio off by 0.5 %.
TRUTH_OVERRIDES = (
    ("h0_W_per_m2K", 1.05),
    ("h1_W_per_m2K3", 0.94),
    ("rho_A0_ohm_m", 1.03),
    ("rho_M0_ohm_m", 1.025),
)


def _matrix_systems() -> dict:
    """The registered systems with a case matrix, by their tag (``L``, ``NL``)."""
    return {spec.case_tag: spec for spec in all_systems() if spec.case_tag}


def case_tags() -> tuple[str, ...]:
    return tuple(_matrix_systems())


def _spec_of_tag(tag: str):
    specs = _matrix_systems()
    if tag not in specs:
        raise InputError("case", tag, f"no case matrix for {tag!r}; valid: {', '.join(specs)}")
    return specs[tag]


def _seed(name: str) -> int:
    return zlib.crc32(name.encode()) % (2**31)


def natural_scenario(proto: str, system: str = "L") -> Scenario:
    if proto == "NP":
        return Scenario(
            name=NP_CASE, system="manipulator", preset=NP_PRESET,
            description="manipulator at theta0 = -5.8 deg, one slow ramp past the angle of "
                        "largest wire stress (non-proportional loading), natural cooling",
            voltage_protocol="non-proportional",
            voltage_points=tuple(protocols.protocol_points("non-proportional")),
            seed=_seed(NP_CASE), truth_overrides=TRUTH_OVERRIDES)
    spec = _spec_of_tag(system)
    protocol = spec.case_protocols[proto]
    name = f"{proto}-{system}-natural"
    return Scenario(
        name=name, system=spec.name, preset=spec.default_preset,
        description=f"{protocol} protocol, natural cooling (no fan)",
        voltage_protocol=protocol, voltage_points=tuple(protocols.protocol_points(protocol)),
        seed=_seed(name), truth_overrides=TRUTH_OVERRIDES,
    )


def calibration_scenario(system: str = "L") -> Scenario:
    """``CAL-<tag>``: the matrix's wire (the same truth) on the ``calibration`` protocol
    with the laser, natural cooling: the one run a user's baseline map is fitted on."""
    spec = _spec_of_tag(system if system in _matrix_systems()
                        else system_spec(system).case_tag)
    name = f"CAL-{spec.case_tag}"
    levels = dict(spec.calibration_levels)
    return Scenario(
        name=name, system=spec.name, preset=spec.default_preset,
        description="calibration run: two full cycles, a partial heating and a partial "
                    "cooling, natural cooling",
        voltage_protocol="calibration",
        voltage_points=tuple(protocols.protocol_points("calibration", **levels)),
        protocol_levels=tuple(levels.items()), seed=_seed(name), truth_overrides=TRUTH_OVERRIDES)


@functools.lru_cache(maxsize=8)
def anchors(proto: str, system: str = "L") -> dict[str, float]:
    """Fan start times (peak, transient, boundary) from the natural response's truth."""
    from .simulate import simulate_truth

    sc = natural_scenario(proto, system)
    truth = simulate_truth(sc)
    t, d = truth.time_s, truth.output
    t0, t1 = protocols.partial_windows(sc.voltage_protocol, sc.voltage_points)[0]
    win = (t >= t0) & (t <= t1)
    tw, dw = t[win], d[win]
    d_start = dw[0]
    k = int(np.argmax(dw)) if proto == "PH" else int(np.argmin(dw))
    t_peak, d_peak = tw[k], dw[k]
    half = d_start + 0.5 * (d_peak - d_start)
    before = dw[: k + 1]
    crossed = before >= half if proto == "PH" else before <= half
    t_transient = tw[int(np.argmax(crossed))]
    return {"peak": float(t_peak), "transient": float(t_transient),
            "boundary": float(0.5 * (t_peak + t_transient))}


def case_names(system: str = "L") -> list[str]:
    """The named cases of a system's matrix (by its tag, name or alias)."""
    tag = system if system in _matrix_systems() else system_spec(system).case_tag
    spec = _spec_of_tag(tag)
    system = tag
    names = []
    for proto in spec.case_protocols:
        names.append(f"{proto}-{system}-natural")
        for roman in spec.case_romans:
            for level in FAN_LEVELS:
                names.append(f"{proto}-{system}-{roman}-{level}")
    if system == "NL":
        names.append(NP_CASE)
    return names


def describe(name: str) -> str:
    if name == NP_CASE:
        return "manipulator at -5.8 deg, non-proportional loading (stress peaks mid-stroke)"
    proto, system, kind, *rest = name.split("-")
    protocol = _spec_of_tag(system).case_protocols[proto]
    if kind == "natural":
        return f"{protocol}, natural cooling"
    group = next(g for g, members in GROUPS.items() if kind in members)
    duration = DURATIONS_S[GROUPS[group].index(kind)]
    what = "angle" if system == "NL" else "displacement"
    where = {"peak": f"at the {what} " + ("maximum" if proto == "PH" else "minimum"),
             "transient": "during the transformation",
             "boundary": "between transformation and " + ("maximum" if proto == "PH"
                                                          else "minimum")}[group]
    return f"{protocol}, fan {rest[0]} for {duration:g} s {where} of the first partial " + (
        "heating" if proto == "PH" else "cooling")


def wire_case(name: str, population: str | None = None, seed: int = 0) -> Scenario:
    """``W07/PH-L-V-medium``: the case with wire 7 of a population (default: the system's
    first, ``tolerance`` for the V-wire) drawn with ``seed`` as its truth. The wire replaces
    the matrix's few-percent ``TRUTH_OVERRIDES``; the filters still get the nominal preset."""
    from .populations import default_population, parse_wire
    from .populations import population as population_named

    label, _, case = name.partition("/")
    wire = parse_wire(label)
    base = case_scenario(case)
    pop = (population_named(population) if population
           else default_population(base.system))
    if pop.system != system_spec(base.system).name:
        raise InputError("population", pop.name, f"a population of {pop.system} wires; "
                         f"{case} is a {base.system} case")
    return replace(base, name=name, seed=_seed(name),
                   truth_overrides=pop.draw(seed, wire),
                   wire=f"{pop.name} seed {seed} {label}",
                   description=f"{base.description}; wire {label} of {pop.name} (seed {seed})")


def case_scenario(name: str, population: str | None = None, population_seed: int = 0
                  ) -> Scenario:
    """The scenario of a named case (unknown names list the valid pattern); ``W07/<case>``
    names wire 7 of ``population`` drawn with ``population_seed`` (:func:`wire_case`)."""
    if "/" in name:
        return wire_case(name, population, population_seed)
    parts = name.split("-")
    valid = ("valid: CAL-L, CAL-NL, {PH,PC}-L-natural, {PH,PC}-L-{I..IX}-{low,medium,high}, "
             "{PH,PC}-NL-natural, {PH,PC}-NL-{I..VI}-{low,medium,high}, NP-natural, each also "
             "as a population wire W01/<case>; see `smasense cases`")
    if name == NP_CASE:
        return natural_scenario("NP", "NL")
    specs = _matrix_systems()
    if len(parts) == 2 and parts[0] == "CAL" and parts[1] in specs:
        return calibration_scenario(parts[1])
    if (len(parts) not in (3, 4) or parts[1] not in specs
            or parts[0] not in specs[parts[1]].case_protocols):
        raise InputError("case", name, f"unknown case; {valid}")
    proto, system = parts[0], parts[1]
    base = natural_scenario(proto, system)
    if len(parts) == 3:
        if parts[2] != "natural":
            raise InputError("case", name, f"unknown case; {valid}")
        return base
    roman, level = parts[2], parts[3]
    if roman not in specs[system].case_romans or level not in FAN_LEVELS:
        raise InputError("case", name, f"unknown case; {valid}")
    group = next(g for g, members in GROUPS.items() if roman in members)
    duration = DURATIONS_S[GROUPS[group].index(roman)]
    start = round(anchors(proto, system)[group], 2)
    return replace(base, name=name, description=describe(name), seed=_seed(name),
                   fan=(FanEvent(start, duration, level),))
