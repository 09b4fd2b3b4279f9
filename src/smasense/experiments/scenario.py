"""Virtual experiments as data: a scenario (TOML) describes one run of the virtual rig.

```toml
[scenario]
name = "my-run"
system = "v-wire"               # the spring-biased V-wire (Chs 3-4) or "manipulator" (Ch. 5)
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

[truth_overrides]               # multiplicative factors on preset values, truth only
h0_W_per_m2K = 1.05
```

Every problem is one :class:`~smasense.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..parameters import SCHEMA
from . import protocols

SYSTEMS = ("v-wire", "manipulator")
DEFAULT_PRESETS = {"v-wire": "wire-table4.3", "manipulator": "manipulator-table5.3"}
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
    duration_s: float | None = None
    time_step_s: float = 0.01
    sample_rate_Hz: float = 20.0
    ambient_temperature_K: float | None = None
    seed: int = 0
    fan: tuple[FanEvent, ...] = ()
    fan_model: FanModel = field(default_factory=FanModel)
    rig: Rig = field(default_factory=Rig)
    truth_overrides: tuple[tuple[str, float], ...] = ()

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
        for key in ("hardening", "yield_function", "duration_s", "ambient_temperature_K"):
            value = getattr(self, key)
            if value is not None:
                head["yield" if key == "yield_function" else key] = value
        out: dict[str, Any] = {"scenario": head}
        if self.voltage_protocol:
            out["voltage"] = {"protocol": self.voltage_protocol}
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


# -- reading and validation ------------------------------------------------------------------
def _close(word, options) -> str:
    m = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, problem: str):
        raise InputError(self.source, key, problem)

    def table(self, data, name, allowed, required=False):
        t = data.get(name)
        if t is None:
            if required:
                self.fail(f"[{name}]", "missing table")
            return {}
        if not isinstance(t, dict):
            self.fail(name, "must be a table")
        for key in t:
            if key not in allowed:
                self.fail(f"{name}.{key}", f"unknown key{_close(key, allowed)}; valid: "
                          f"{', '.join(allowed)}")
        return t

    def number(self, t, table, key, default=None, positive=False, non_negative=False,
               integer=False):
        if key not in t:
            if default is None and not (positive or non_negative or integer):
                return None
            return default
        v = t[key]
        where = f"{table}.{key}"
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(where, f"must be a number, got {v!r}")
        if integer and not float(v).is_integer():
            self.fail(where, f"must be an integer, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(where, f"must be finite, got {v!r}")
        if positive and v <= 0:
            self.fail(where, f"must be > 0, got {v:g}")
        if non_negative and v < 0:
            self.fail(where, f"must be >= 0, got {v:g}")
        return int(v) if integer else v

    def string(self, t, table, key, default=None, choices=None):
        if key not in t:
            return default
        v = t[key]
        if not isinstance(v, str):
            self.fail(f"{table}.{key}", f"must be a string, got {v!r}")
        if choices and v not in choices:
            self.fail(f"{table}.{key}", f"unknown value {v!r}; valid: {', '.join(choices)}")
        return v


SCENARIO_KEYS = ("name", "description", "system", "preset", "model", "hardening", "yield",
                 "duration_s", "time_step_s", "sample_rate_Hz", "ambient_temperature_K", "seed")
VOLTAGE_KEYS = ("protocol", "points", "levels")
FAN_KEYS = ("start_s", "duration_s", "level", "air_speed_m_per_s")
FAN_MODEL_KEYS = tuple(FanModel.__dataclass_fields__)
RIG_KEYS = tuple(Rig.__dataclass_fields__)
TABLES = ("scenario", "voltage", "fan", "fan_model", "rig", "truth_overrides")


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    r = _Reader(source)
    for name in data:
        if name not in TABLES:
            r.fail(f"[{name}]", f"unknown table{_close(name, TABLES)}; valid: {', '.join(TABLES)}")
    head = r.table(data, "scenario", SCENARIO_KEYS, required=True)
    name = r.string(head, "scenario", "name", default=Path(source).stem)
    system = r.string(head, "scenario", "system", "v-wire", SYSTEMS)
    preset = r.string(head, "scenario", "preset", DEFAULT_PRESETS[system])
    model = r.string(head, "scenario", "model", "modified")
    time_step = r.number(head, "scenario", "time_step_s", 0.01, positive=True)
    rate = r.number(head, "scenario", "sample_rate_Hz", 20.0, positive=True)
    ratio = 1.0 / (rate * time_step)
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        r.fail("scenario.sample_rate_Hz",
               f"the sample period 1/{rate:g} s must be a whole multiple of time_step_s "
               f"({time_step:g} s)")
    seed = r.number(head, "scenario", "seed", 0, integer=True)
    if seed < 0:
        r.fail("scenario.seed", f"must be >= 0, got {seed}")

    volt = r.table(data, "voltage", VOLTAGE_KEYS, required=True)
    protocol = r.string(volt, "voltage", "protocol", None, tuple(protocols.PROTOCOLS))
    if (protocol is None) == ("points" not in volt):
        r.fail("voltage", "give either protocol or points")
    if protocol is not None:
        levels = volt.get("levels", {})
        if not isinstance(levels, dict):
            r.fail("voltage.levels", "must be a table of protocol keyword = value")
        try:
            points = protocols.protocol_points(protocol, **levels)
        except TypeError as exc:
            r.fail("voltage.levels", f"not accepted by protocol {protocol!r}: {exc}")
    else:
        raw = volt["points"]
        if not isinstance(raw, list) or len(raw) < 2:
            r.fail("voltage.points", "must be a list of at least two [time_s, volts] pairs")
        points = []
        for i, pair in enumerate(raw):
            if (not isinstance(pair, list) or len(pair) != 2
                    or not all(isinstance(x, int | float) and not isinstance(x, bool)
                               for x in pair)):
                r.fail(f"voltage.points[{i}]", f"must be [time_s, volts], got {pair!r}")
            points.append((float(pair[0]), float(pair[1])))
        times = [p[0] for p in points]
        if times[0] != 0.0:
            r.fail("voltage.points[0]", f"must start at time 0, got {times[0]:g} s")
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                r.fail(f"voltage.points[{i}]", f"time goes backwards or repeats ({times[i]:g} s "
                       f"after {times[i - 1]:g} s)")
    for i, (_, volts) in enumerate(points):
        if not 0.0 <= volts <= 20.0:
            r.fail(f"voltage.points[{i}]", f"{volts:g} V is outside the supply's 0-20 V")

    duration = r.number(head, "scenario", "duration_s", None)
    if duration is not None and duration <= 0:
        r.fail("scenario.duration_s", f"must be > 0, got {duration:g}")
    end = duration if duration is not None else points[-1][0]
    ambient = r.number(head, "scenario", "ambient_temperature_K", None)
    if ambient is not None and ambient <= 0:
        r.fail("scenario.ambient_temperature_K", f"must be > 0 K, got {ambient:g}")

    fans_raw = data.get("fan", [])
    if isinstance(fans_raw, dict):
        fans_raw = [fans_raw]
    if not isinstance(fans_raw, list):
        r.fail("fan", "must be an array of tables ([[fan]])")
    fans = []
    for i, ev in enumerate(fans_raw):
        tag = f"fan[{i}]"
        if not isinstance(ev, dict):
            r.fail(tag, "must be a table")
        for key in ev:
            if key not in FAN_KEYS:
                r.fail(f"{tag}.{key}", f"unknown key{_close(key, FAN_KEYS)}; valid: "
                       f"{', '.join(FAN_KEYS)}")
        start = r.number(ev, tag, "start_s", 0.0, non_negative=True)
        if "start_s" not in ev:
            r.fail(f"{tag}.start_s", "missing value")
        dur = r.number(ev, tag, "duration_s", 0.0, positive=True)
        level = r.string(ev, tag, "level", None, FAN_LEVELS)
        speed = r.number(ev, tag, "air_speed_m_per_s", None)
        if (level is None) == (speed is None):
            r.fail(tag, "give either level or air_speed_m_per_s")
        if speed is not None and speed <= 0:
            r.fail(f"{tag}.air_speed_m_per_s", f"must be > 0, got {speed:g}")
        if start + dur > end + 1e-9:
            r.fail(f"{tag}.duration_s", f"the fan runs past the end of the run ({start + dur:g} s "
                   f"> {end:g} s)")
        fans.append(FanEvent(start, dur, level, speed))
    fans.sort(key=lambda e: e.start_s)
    for a, b in zip(fans, fans[1:], strict=False):
        if b.start_s < a.end_s:
            r.fail("fan", f"events overlap ({a.start_s:g}-{a.end_s:g} s and {b.start_s:g} s)")

    fm = r.table(data, "fan_model", FAN_MODEL_KEYS)
    fan_model = FanModel(
        time_constant_s=r.number(fm, "fan_model", "time_constant_s", 0.5, non_negative=True),
        air_speed_high_m_per_s=r.number(fm, "fan_model", "air_speed_high_m_per_s", 2.5,
                                        positive=True),
    )
    rg = r.table(data, "rig", RIG_KEYS)
    defaults = Rig()
    rig_values = {}
    for key in RIG_KEYS:
        default = getattr(defaults, key)
        if key == "adc_bits":
            bits = r.number(rg, "rig", key, default, integer=True)
            if not 8 <= bits <= 32:
                r.fail("rig.adc_bits", f"must lie in 8-32, got {bits}")
            rig_values[key] = bits
        elif key in ("series_resistor_ohm", "v_total_range_V", "v_r0_range_V",
                     "laser_gain_mm_per_V", "encoder_gain_deg_per_V"):
            rig_values[key] = r.number(rg, "rig", key, default, positive=True)
        elif key in ("laser_zero_V", "encoder_zero_V"):
            rig_values[key] = r.number(rg, "rig", key, default)
        else:
            rig_values[key] = r.number(rg, "rig", key, default, non_negative=True)
    rig = Rig(**rig_values)

    overrides_raw = data.get("truth_overrides", {})
    if not isinstance(overrides_raw, dict):
        r.fail("truth_overrides", "must be a table of preset key = factor")
    overrides = []
    for key, factor in overrides_raw.items():
        spec = SCHEMA.get(key)
        if spec is None or spec.kind is not float:
            r.fail(f"truth_overrides.{key}", f"not a numeric preset key{_close(key, SCHEMA)}")
        factor = r.number(overrides_raw, "truth_overrides", key, None)
        if factor <= 0:
            r.fail(f"truth_overrides.{key}", f"factor must be > 0, got {factor:g}")
        overrides.append((key, factor))

    return Scenario(
        name=name, description=r.string(head, "scenario", "description", ""), system=system,
        preset=preset, model=model, hardening=r.string(head, "scenario", "hardening", None),
        yield_function=r.string(head, "scenario", "yield", None), voltage_protocol=protocol,
        voltage_points=tuple(points), duration_s=duration, time_step_s=time_step,
        sample_rate_Hz=rate, ambient_temperature_K=ambient, seed=seed, fan=tuple(fans),
        fan_model=fan_model, rig=rig, truth_overrides=tuple(overrides),
    )


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), None, "no such scenario file")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, f"malformed TOML: {exc}") from None
    return scenario_from_dict(data, str(path))
