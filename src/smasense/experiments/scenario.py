"""Virtual experiments as data: a scenario (TOML) describes one run of the virtual rig.

```toml
[scenario]
name = "my-run"
system = "v-wire"               # a registered system: "v-wire" (Chs 3-4), "manipulator" (Ch. 5)
preset = "wire-table4.3"        # shipped name or path (default: manipulator-table5.3 for it)
duration_s = 200.0              # default: the end of the voltage profile
time_step_s = 0.01              # simulation step of the truth
sample_rate_Hz = 20.0           # the DAQ's rate; 1/rate must be a multiple of the step
ambient_temperature_K = 296.68  # default: the preset's initial temperature
seed = 1                        # sensor noise (numpy Generator)

[voltage]                       # across wire + R0 (the supply), 0-20 V
protocol = "partial-heating"    # or: points = [[0.0, 1.0], [20.0, 19.0], ...]

[[fan]]                         # any number of fan events
start_s = 52.0
duration_s = 3.0
level = "medium"                # low | medium | high, or air_speed_m_per_s = 2.0

[fan_model]                     # optional: how the virtual fan blows
time_constant_s = 0.5
air_speed_high_m_per_s = 2.5

[rig]                           # optional: divider and sensor channels
series_resistor_ohm = 5.0
v_total_noise_V = 2e-3

[truth_overrides]               # the truth's wire only (D27): a factor, an offset, a value
h0_W_per_m2K = 1.05             # a number: a factor on the preset's value
A_s_K = "+4"                    # "+x" / "-x": an offset in the key's unit
calibration_stress_Pa = "=100e6"  # "=x": the value
delta_cv_in_theta = true        # switches and choices: the value
```

A population wire (``W07/PH-L-V-medium``, :mod:`smasense.experiments.populations`) is a
case whose truth overrides are drawn from tolerance bands; ``wire`` in ``[scenario]``
records which (``"tolerance seed 0 W07"``).

Every problem is one :class:`~smasense.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from .. import schema as S
from ..errors import InputError
from ..material.constants import MODELS
from ..parameters import HARDENING_KINDS, SCHEMA, YIELD_KINDS
from ..systems import check_system, system_spec
from . import protocols

FAN_LEVELS = ("low", "medium", "high")
FAN_LEVEL_CODE = {"off": 0, "low": 1, "medium": 2, "high": 3, "custom": 4}
# fan speeds at 4, 8 and 12 V (Sec. 4.7); the air speed at the wire scales with rpm
FAN_RPM = {"low": 860.0, "medium": 1778.0, "high": 2637.0}


@dataclass(frozen=True)
class FanEvent:
    start_s: float
    duration_s: float
    level: str | None = None
    air_speed_m_per_s: float | None = None

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class FanModel:
    """The virtual fan: air speed at the wire per level, and its spin-up/down lag."""

    time_constant_s: float = 0.5
    air_speed_high_m_per_s: float = 2.5

    def air_speed(self, event: FanEvent) -> float:
        if event.air_speed_m_per_s is not None:
            return event.air_speed_m_per_s
        return self.air_speed_high_m_per_s * FAN_RPM[event.level] / FAN_RPM["high"]


@dataclass(frozen=True)
class Rig:
    """Divider, DAQ channels (NI 9219-like); the V-wire rig's laser and thermocouple, the
    manipulator's rotary encoder and force sensor."""

    series_resistor_ohm: float = 5.0
    v_total_noise_V: float = 2e-3
    v_r0_noise_V: float = 5e-4
    v_total_range_V: float = 60.0
    v_r0_range_V: float = 4.0
    adc_bits: int = 24
    laser_noise_V: float = 4e-4  # 10 µm resolution of the optoNCDT 1402 at 25 mm/V
    laser_gain_mm_per_V: float = 25.0  # Eq. (3.50)
    laser_zero_V: float = 1.0
    encoder_noise_V: float = 1e-3  # JT22 rotary encoder on the NI 9219: 0.08 deg rms
    encoder_gain_deg_per_V: float = 80.0  # Eq. (5.28): 320 deg over 0.5-4.5 V
    encoder_zero_V: float = 1.5
    force_noise_N: float = 0.02  # ATI Gamma SI-65-5, F_z resolution about 1/80 N
    thermocouple_noise_K: float = 0.5
    thermocouple_time_constant_s: float = 0.1


@dataclass(frozen=True)
class Scenario:
    name: str
    voltage_points: tuple[tuple[float, float], ...]
    system: str = "v-wire"
    preset: str = "wire-table4.3"
    description: str = ""
    model: str = "modified"
    hardening: str | None = None
    yield_function: str | None = None
    voltage_protocol: str | None = None
    protocol_levels: tuple[tuple[str, Any], ...] = ()  # the protocol's levels not at default
    duration_s: float | None = None
    time_step_s: float = 0.01
    sample_rate_Hz: float = 20.0
    ambient_temperature_K: float | None = None
    seed: int = 0
    fan: tuple[FanEvent, ...] = ()
    fan_model: FanModel = field(default_factory=FanModel)
    rig: Rig = field(default_factory=Rig)
    truth_overrides: tuple[tuple[str, Any], ...] = ()
    wire: str = ""  # the population wire the truth overrides were drawn for, if any

    @property
    def end_s(self) -> float:
        return self.duration_s if self.duration_s is not None else self.voltage_points[-1][0]

    @property
    def steps_per_sample(self) -> int:
        return int(round(1.0 / (self.sample_rate_Hz * self.time_step_s)))

    def with_seed(self, seed: int | None) -> Scenario:
        return self if seed is None else replace(self, seed=int(seed))

    def to_dict(self) -> dict[str, Any]:
        """A plain dictionary that :func:`scenario_from_dict` reads back (TOML layout)."""
        head: dict[str, Any] = {"name": self.name, "system": self.system, "preset": self.preset,
                                "model": self.model, "time_step_s": self.time_step_s,
                                "sample_rate_Hz": self.sample_rate_Hz, "seed": self.seed}
        if self.description:
            head["description"] = self.description
        if self.wire:
            head["wire"] = self.wire
        for key in ("hardening", "yield_function", "duration_s", "ambient_temperature_K"):
            value = getattr(self, key)
            if value is not None:
                head["yield" if key == "yield_function" else key] = value
        out: dict[str, Any] = {"scenario": head}
        if self.voltage_protocol:
            out["voltage"] = {"protocol": self.voltage_protocol}
            if self.protocol_levels:
                out["voltage"]["levels"] = {k: list(v) if isinstance(v, tuple) else v
                                            for k, v in self.protocol_levels}
        else:
            out["voltage"] = {"points": [list(p) for p in self.voltage_points]}
        fans = []
        for ev in self.fan:
            d: dict[str, Any] = {"start_s": ev.start_s, "duration_s": ev.duration_s}
            if ev.level is not None:
                d["level"] = ev.level
            else:
                d["air_speed_m_per_s"] = ev.air_speed_m_per_s
            fans.append(d)
        if fans:
            out["fan"] = fans
        out["fan_model"] = asdict(self.fan_model)
        out["rig"] = asdict(self.rig)
        if self.truth_overrides:
            out["truth_overrides"] = dict(self.truth_overrides)
        return out

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(self.to_dict())


# -- reading and validation (the schema layer, docs/decisions.md, D19) ------------------------
MAX_SUPPLY_V = 20.0
MAX_VOLTAGE_POINTS = 100_000
MAX_FAN_EVENTS = 10_000
SCENARIO_SPEC = S.Table({
    "name": S.string(),
    "description": S.string(),
    "system": S.Field("string", default="v-wire", check=check_system),
    "preset": S.string(),
    "model": S.string(MODELS, default="modified"),
    "hardening": S.string(HARDENING_KINDS),
    "yield": S.string(YIELD_KINDS),
    "duration_s": S.number(0.0, lo_open=True),
    "time_step_s": S.number(1e-6, 1.0, default=0.01),
    "sample_rate_Hz": S.number(1e-3, 1e5, default=20.0),
    "ambient_temperature_K": S.number(200.0, 450.0),
    "seed": S.integer(0, 2**63 - 1, default=0),
    "wire": S.string(),
})
VOLTAGE_SPEC = S.Table({"protocol": S.string(tuple(protocols.PROTOCOLS)),
                        "points": S.Field("any"), "levels": S.Field("any")})
FAN_SPEC = S.Table({
    "start_s": S.number(0.0, required=True),
    "duration_s": S.number(0.0, lo_open=True, required=True),
    "level": S.string(FAN_LEVELS),
    "air_speed_m_per_s": S.number(0.0, 100.0, lo_open=True),
})
FAN_MODEL_SPEC = S.Table({
    "time_constant_s": S.number(0.0, 60.0, default=FanModel.time_constant_s),
    "air_speed_high_m_per_s": S.number(0.0, 100.0, lo_open=True,
                                       default=FanModel.air_speed_high_m_per_s),
})


RIG_RANGES = {  # what a DAQ and sensors on an SMA wire rig can be (lo, hi), SI units
    "series_resistor_ohm": (1e-3, 1e6), "v_total_noise_V": (0.0, 10.0),
    "v_r0_noise_V": (0.0, 10.0), "v_total_range_V": (0.1, 1e4), "v_r0_range_V": (0.01, 1e4),
    "laser_noise_V": (0.0, 10.0), "laser_gain_mm_per_V": (1e-3, 1e6),
    "laser_zero_V": (-100.0, 100.0), "encoder_noise_V": (0.0, 10.0),
    "encoder_gain_deg_per_V": (1e-3, 1e6), "encoder_zero_V": (-100.0, 100.0),
    "force_noise_N": (0.0, 1e3), "thermocouple_noise_K": (0.0, 100.0),
    "thermocouple_time_constant_s": (0.0, 100.0),
}


def _rig_field(key: str) -> S.Field:
    default = getattr(Rig, key)
    if key == "adc_bits":
        return S.integer(8, 32, default=default)
    lo, hi = RIG_RANGES[key]
    return S.number(lo, hi, default=default)


RIG_SPEC = S.Table({key: _rig_field(key) for key in Rig.__dataclass_fields__})
TABLES = ("scenario", "voltage", "fan", "fan_model", "rig", "truth_overrides")
SCENARIO_KEYS = SCENARIO_SPEC.keys_
FAN_KEYS = FAN_SPEC.keys_
RIG_KEYS = RIG_SPEC.keys_


def _level_field(name: str, default) -> S.Field:
    """The range of one protocol keyword, from its name: ``*_s`` a duration (> 0),
    ``*_v`` a supply voltage (0-20 V), a tuple of voltages a list of them."""
    if isinstance(default, tuple):
        return S.number_list(0.0, MAX_SUPPLY_V, max_items=1000)
    if name.endswith("_s"):
        return S.number(0.0, 1e6, lo_open=True)
    return S.number(0.0, MAX_SUPPLY_V)


def _protocol_levels(protocol: str, levels, source: str) -> dict:
    import inspect

    params = inspect.signature(protocols.PROTOCOLS[protocol]).parameters
    spec = S.Table({k: _level_field(k, p.default) for k, p in params.items()})
    return spec.read(levels, source, "voltage.levels")


def _read_points(raw, source: str) -> list[tuple[float, float]]:
    where = "voltage.points"
    if not isinstance(raw, list) or len(raw) < 2:
        raise InputError(source, where, "must be a list of at least two [time_s, volts] pairs")
    if len(raw) > MAX_VOLTAGE_POINTS:
        raise InputError(source, where, f"at most {MAX_VOLTAGE_POINTS} points, got {len(raw)}")
    pair = S.number_list(min_items=2, max_items=2)
    return [tuple(pair.read(p, source, f"{where}[{i}]")) for i, p in enumerate(raw)]


def _read_voltage(data: dict, source: str):
    if "voltage" not in data:
        raise InputError(source, "[voltage]", "missing table")
    volt = VOLTAGE_SPEC.read(data["voltage"], source, "voltage")
    protocol = volt.get("protocol")
    if (protocol is None) == ("points" not in volt):
        raise InputError(source, "voltage", "give either protocol or points")
    if protocol is not None:
        levels = _protocol_levels(protocol, volt.get("levels", {}), source)
        points = protocols.protocol_points(protocol, **levels)

        def at(i):  # a protocol's points come from its levels
            return "voltage.levels"
    else:
        if "levels" in volt:
            raise InputError(source, "voltage.levels", "only a protocol takes levels")
        points = _read_points(volt["points"], source)

        def at(i):
            return f"voltage.points[{i}]"
    # the same rules for a protocol's points as for points written by hand
    if points[0][0] != 0.0:
        raise InputError(source, at(0), f"must start at time 0, got {points[0][0]:g} s")
    for i in range(1, len(points)):
        if not points[i][0] > points[i - 1][0]:
            raise InputError(source, at(i), f"time goes backwards or repeats ({points[i][0]:g} s "
                             f"after {points[i - 1][0]:g} s)")
    for i, (_, volts) in enumerate(points):
        if not 0.0 <= volts <= MAX_SUPPLY_V:
            raise InputError(source, at(i), f"{volts:g} V is outside the supply's "
                             f"0-{MAX_SUPPLY_V:g} V")
    levels = tuple((k, tuple(v) if isinstance(v, list) else v)
                   for k, v in (volt.get("levels") or {}).items()) if protocol else ()
    return protocol, points, levels


def _read_fans(data: dict, end: float, source: str) -> tuple[FanEvent, ...]:
    raw = S.tables(FAN_SPEC, max_items=MAX_FAN_EVENTS, default=[]).read(
        data.get("fan", []), source, "fan")
    fans = []
    for i, ev in enumerate(raw):
        tag = f"fan[{i}]"
        level, speed = ev.get("level"), ev.get("air_speed_m_per_s")
        if (level is None) == (speed is None):
            raise InputError(source, tag, "give either level or air_speed_m_per_s")
        if ev["start_s"] + ev["duration_s"] > end + 1e-9:
            raise InputError(source, f"{tag}.duration_s", f"the fan runs past the end of the run "
                             f"({ev['start_s'] + ev['duration_s']:g} s > {end:g} s)")
        fans.append(FanEvent(ev["start_s"], ev["duration_s"], level, speed))
    fans.sort(key=lambda e: e.start_s)
    for a, b in zip(fans, fans[1:], strict=False):
        if b.start_s < a.end_s:
            raise InputError(source, "fan", f"events overlap ({a.start_s:g}-{a.end_s:g} s and "
                             f"{b.start_s:g} s)")
    return tuple(fans)


def offset_text(x: float) -> str:
    """The canonical text of an additive truth override (``"+4.0"``, ``"-0.5"``)."""
    return ("+" if x >= 0 else "") + repr(float(x))


def value_text(x: float) -> str:
    """The canonical text of a value truth override (``"=100000000.0"``)."""
    return f"={float(x)!r}"


def parse_truth_override(key: str, value: Any, source: str) -> Any:
    """One truth override, checked (D27): on a numeric key a number is a factor, a string
    ``"+4"``/``"-0.5e-3"`` an additive offset and ``"=100e6"`` a value; on a switch or a
    choice (``delta_cv_in_theta``, ``hardening``, ``yield_function``) the value itself."""
    where = f"truth_overrides.{key}"
    spec = SCHEMA.get(key)
    if spec is None:
        raise InputError(source, where, f"not a preset key{S.close_match(key, SCHEMA)}")
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise InputError(source, where, f"must be true or false, got {value!r}")
        return value
    if spec.kind is str:
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise InputError(source, where, f"must be one of {', '.join(spec.choices)}, "
                             f"got {value!r}")
        return value
    if isinstance(value, str):
        text = value.strip()
        if text[:1] not in ("+", "-", "="):
            raise InputError(source, where, f"{value!r}: give a factor (1.05), an offset "
                             "(\"+4\", \"-0.5\") or a value (\"=100e6\")")
        body = text[1:] if text[0] == "=" else text
        number = S.number(-1e12, 1e12).read(_float_or(body), source, where)
        return value_text(number) if text[0] == "=" else offset_text(number)
    return S.number(0.0, 100.0, lo_open=True).read(value, source, where)


def _float_or(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def _read_truth_overrides(data: dict, source: str) -> tuple[tuple[str, Any], ...]:
    raw = data.get("truth_overrides", {})
    if not isinstance(raw, dict):
        raise InputError(source, "truth_overrides",
                         "must be a table of preset key = factor, \"+offset\" or \"=value\"")
    return tuple((key, parse_truth_override(key, value, source)) for key, value in raw.items())


def _check_size(end: float, time_step: float, rate: float, source: str) -> None:
    from .. import limits

    steps = end / time_step
    needed = steps * limits.BYTES_PER_SIMULATION_STEP + end * rate * limits.BYTES_PER_SAMPLE
    limits.require_memory(needed, source, "scenario.duration_s",
                          f"{steps:.3g} simulation steps ({end:g} s at a {time_step:g} s step)")


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    if not isinstance(data, dict):
        raise InputError(source, None, "must be a TOML document of tables")
    for name in data:
        if name not in TABLES:
            raise InputError(source, f"[{name}]", f"unknown table{S.close_match(name, TABLES)}; "
                             f"valid: {', '.join(TABLES)}")
    if "scenario" not in data:
        raise InputError(source, "[scenario]", "missing table")
    head = SCENARIO_SPEC.read(data["scenario"], source, "scenario")
    spec = system_spec(head["system"])
    system = spec.name
    time_step, rate = head["time_step_s"], head["sample_rate_Hz"]
    ratio = 1.0 / (rate * time_step)
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise InputError(source, "scenario.sample_rate_Hz",
                         f"the sample period 1/{rate:g} s must be a whole multiple of "
                         f"time_step_s ({time_step:g} s)")
    protocol, points, levels = _read_voltage(data, source)
    duration = head.get("duration_s")
    end = duration if duration is not None else points[-1][0]
    _check_size(end, time_step, rate, source)
    if end * rate < 2:
        raise InputError(source, "scenario.duration_s", f"{end:g} s at {rate:g} Hz gives fewer "
                         "than 2 samples")
    fm = FAN_MODEL_SPEC.read(data.get("fan_model", {}), source, "fan_model")
    scenario = Scenario(
        name=head.get("name", Path(source).stem), description=head.get("description", ""),
        system=system, preset=head.get("preset", spec.default_preset), model=head["model"],
        hardening=head.get("hardening"), yield_function=head.get("yield"),
        voltage_protocol=protocol, protocol_levels=levels, voltage_points=tuple(points),
        duration_s=duration, time_step_s=time_step, sample_rate_Hz=rate,
        ambient_temperature_K=head.get("ambient_temperature_K"), seed=head["seed"],
        fan=_read_fans(data, end, source), fan_model=FanModel(**fm),
        rig=Rig(**RIG_SPEC.read(data.get("rig", {}), source, "rig")),
        truth_overrides=_read_truth_overrides(data, source), wire=head.get("wire", ""),
    )
    _check_truth(scenario, source)
    return scenario


def _check_truth(scenario: Scenario, source: str) -> None:
    """The scenario's preset and its truth's overrides, checked now, the file named: a
    preset that cannot be loaded, or an override it refuses, is the scenario's error."""
    from .simulate import truth_preset

    try:
        truth_preset(scenario)
    except InputError as exc:
        inner: list[str] = []
        if str(exc.source).startswith("truth_overrides"):  # an override the preset refuses
            field = f"truth_overrides.{exc.field}" if exc.field else "truth_overrides"
        elif str(exc.field).startswith("truth_overrides"):
            field = str(exc.field)
        else:  # the preset itself: its name, or its file's own error
            field = "scenario.preset"
            inner = [str(x) for x in (exc.source, exc.field) if x and x != "preset"]
        raise InputError(source, field, ": ".join([*inner, exc.problem])) from None


def load_scenario(path: str | Path) -> Scenario:
    return scenario_from_dict(S.read_toml(path, "scenario file"), str(path))
