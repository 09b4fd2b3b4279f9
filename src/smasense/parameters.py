"""Named, citable parameter presets whose keys carry their SI unit.

A preset is a TOML file with a ``[preset]`` table (name, source, citation, notes) and
tables that group the values (``[material]``, ``[model]``, ``[thermal]``, ``[electrical]``).
Every key is unique across the groups, so a single value can be overridden by its bare
name (``H=0.04``). Presets are validated on load: an unknown key, a missing value, a value
of the wrong type or outside its physical range, or inconsistent transformation
temperatures each give one :class:`~smasense.errors.ParameterError` naming the key.

>>> from smasense.parameters import load_preset
>>> p = load_preset("wire-table4.3", overrides={"H": 0.036})
>>> p["H"], p.source
(0.036, 'Table 4.3')
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

from . import schema as S
from .errors import InputError, ParameterError

__all__ = [
    "SCHEMA",
    "ParamSpec",
    "Preset",
    "available_presets",
    "load_preset",
    "parse_override",
    "param",
    "preset_files",
    "preset_from_values",
    "register_parameters",
    "shipped_preset_names",
    "unregister_parameters",
]

HARDENING_KINDS = ("polynomial", "cosine", "smooth")
YIELD_KINDS = ("constant", "linear", "exponential")


@dataclass(frozen=True)
class ParamSpec:
    """What one preset key means and which values it may take."""

    key: str
    group: str
    unit: str
    description: str
    kind: type = float
    required: bool = False
    check: Callable[[Any], str | None] | None = None
    choices: tuple[str, ...] = ()
    also_in: tuple[str, ...] = ()  # other tables the key may be written in

    @property
    def groups(self) -> tuple[str, ...]:
        return (self.group, *self.also_in)


def _range(lo: float, hi: float, lo_open: bool = False):
    """A check for a physically plausible range: far outside it a value is a unit or sign
    mistake, and the model's arithmetic would overflow or divide by (almost) zero (D20)."""
    def check(v: float) -> str | None:
        bad = v <= lo if lo_open else v < lo
        if bad or v > hi:
            return f"must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v:g}"
        return None
    return check


_exponent = _range(1.0, 100.0)
_temperature = _range(1.0, 2000.0)
_modulus = _range(1e8, 1e13)
_expansion = _range(-1e-3, 1e-3)
_slope = _range(1e3, 1e10)
_heat_capacity = _range(1e4, 1e9)
_resistivity = _range(1e-10, 1e-3)
_resistivity_slope = _range(-1e-6, 1e-6)
_length = _range(1e-6, 1e3)
_small_length = _range(1e-7, 1.0)


def _spec(key, group, unit, description, kind=float, required=False, check=None, choices=(),
          also_in=()):
    return ParamSpec(key, group, unit, description, kind, required, check, tuple(choices),
                     tuple(also_in))


_SPECS: list[ParamSpec] = [
    # -- material: Tables 2.1, 3.2, 4.3 --------------------------------------------------
    _spec("E_A_Pa", "material", "Pa", "Young's modulus of austenite", required=True,
          check=_modulus),
    _spec("E_M_Pa", "material", "Pa", "Young's modulus of detwinned martensite",
          required=True, check=_modulus),
    _spec("alpha_A_per_K", "material", "1/K", "thermal expansion of austenite", required=True,
          check=_expansion),
    _spec("alpha_M_per_K", "material", "1/K", "thermal expansion of martensite",
          required=True, check=_expansion),
    _spec("C_A_Pa_per_K", "material", "Pa/K",
          "slope of the reverse (austenite) transformation boundaries", required=True,
          check=_slope),
    _spec("C_M_Pa_per_K", "material", "Pa/K",
          "slope of the forward (martensite) transformation boundaries", required=True,
          check=_slope),
    _spec("M_f_K", "material", "K", "martensite finish temperature at zero stress",
          required=True, check=_temperature),
    _spec("M_s_K", "material", "K", "martensite start temperature at zero stress",
          required=True, check=_temperature),
    _spec("A_s_K", "material", "K", "austenite start temperature at zero stress",
          required=True, check=_temperature),
    _spec("A_f_K", "material", "K", "austenite finish temperature at zero stress",
          required=True, check=_temperature),
    _spec("H", "material", "-", "maximum (full detwinning) transformation strain",
          required=True, check=_range(1e-5, 0.2)),
    _spec("T0_K", "material", "K", "reference temperature of the Gibbs energy (2.1)",
          required=True, check=_temperature),
    _spec("density_kg_per_m3", "material", "kg/m^3", "mass density (NiTi about 6450)",
          check=_range(100.0, 1e5)),
    _spec("cv_A_J_per_m3K", "material", "J/(m^3 K)", "volumetric heat capacity, austenite",
          check=_heat_capacity),
    _spec("cv_M_J_per_m3K", "material", "J/(m^3 K)", "volumetric heat capacity, martensite",
          check=_heat_capacity),
    _spec("latent_heat_J_per_kg", "material", "J/kg",
          "latent heat of transformation (lambda; times density per unit volume, decisions D4)",
          check=_range(0.0, 1e7)),
    _spec("gamma", "material", "-", "exponent of the exponential yield threshold (2.20)",
          check=_range(0.0, 1000.0, lo_open=True)),
    _spec("n1", "material", "-", "smooth hardening exponent, forward, xi^n1 (4.6)",
          check=_exponent),
    _spec("n2", "material", "-", "smooth hardening exponent, forward, (1-xi)^n2 (4.6)",
          check=_exponent),
    _spec("n3", "material", "-", "smooth hardening exponent, reverse, xi^n3 (4.6)",
          check=_exponent),
    _spec("n4", "material", "-", "smooth hardening exponent, reverse, (1-xi)^n4 (4.6)",
          check=_exponent),
    _spec("calibration_stress_Pa", "material", "Pa",
          "stress at which the phase diagram is met exactly despite the Delta-S terms "
          "(absent: the study's choice, the phase-diagram stresses at T0)",
          check=_range(0.0, 1e10)),
    # -- model options ---------------------------------------------------------------------
    _spec("hardening", "model", "-", "default hardening function", kind=str,
          choices=HARDENING_KINDS),
    _spec("yield_function", "model", "-", "default yield threshold of the modified model",
          kind=str, choices=YIELD_KINDS),
    _spec("delta_cv_in_theta", "model", "-",
          "keep the Delta-C_v term of Eq. (3.23) in Theta (default false, see docs/material.md)",
          kind=bool),
    _spec("stroke_tolerance", "model", "-",
          "relative std of the wire's stroke that R cannot tell, added to the estimators' "
          "band (absent: 0.06 for an uncalibrated preset, D28; the manipulator's preset: 1.0, "
          "D42; smasense calibrate sets it, D29)",
          check=_range(0.0, 1.0)),
    _spec("innovation_window_s", "model", "s",
          "memory over which the Gaussian filters learn from their innovations the model "
          "error R shows, and add it to R's variance (absent or 0: off, the V-wire; the "
          "manipulator's preset: 3 s, D43)",
          check=_range(0.0, 3600.0)),
    # -- thermal (Eq. 3.11, D17) -----------------------------------------------------------
    _spec("h0_W_per_m2K", "thermal", "W/(m^2 K)", "natural convection coefficient h0 (3.11)",
          check=_range(0.0, 1e4)),
    _spec("h1_W_per_m2K3", "thermal", "W/(m^2 K^3)", "quadratic coefficient h1 (3.11)",
          check=_range(0.0, 10.0)),
    _spec("h_temperature_scale", "thermal", "-",
          "temperature scale of T in h0 + h1 T^2 (decisions D17)", kind=str,
          choices=("celsius", "kelvin")),
    # -- electrical (Eqs 3.38, 4.9, 4.10) ------------------------------------------------------
    _spec("rho_A0_ohm_m", "electrical", "ohm m", "austenite resistivity at A_f (4.10)",
          check=_resistivity),
    _spec("rho_A1_ohm_m_per_K", "electrical", "ohm m/K",
          "temperature coefficient of austenite resistivity (4.10)", check=_resistivity_slope),
    _spec("rho_M0_ohm_m", "electrical", "ohm m", "martensite resistivity at ambient (4.9)",
          check=_resistivity),
    _spec("rho_M1_ohm_m_per_K", "electrical", "ohm m/K",
          "temperature coefficient of martensite resistivity (4.9)", check=_resistivity_slope),
    # -- spring-biased V-shaped wire (Table 3.1, Fig. 3.3, D7) --------------------------
    _spec("wire_diameter_m", "v_wire", "m", "wire diameter d", check=_range(1e-6, 0.01),
          also_in=("manipulator",)),
    _spec("wire_length_m", "v_wire", "m", "installed (pre-strained) length of both halves",
          check=_length),
    _spec("spring_stiffness_N_per_m", "v_wire", "N/m", "bias spring stiffness K_s",
          check=_range(0.0, 1e8, lo_open=True)),
    _spec("initial_stress_Pa", "v_wire", "Pa", "wire stress in the initial configuration",
          check=_range(0.0, 1e10, lo_open=True)),
    _spec("initial_temperature_K", "v_wire", "K", "wire temperature at the start, T_i",
          check=_range(150.0, 500.0), also_in=("manipulator",)),
    _spec("D1_m", "v_wire", "m",
          "distance from the apex X to the supports' line along the spring axis (Fig. 3.3)",
          check=_length),
    # -- 1-DOF rotary manipulator (Table 5.3, Figs 5.1, 5.3) ------------------------------
    _spec("link_mass_kg", "manipulator", "kg", "mass of the link M_l",
          check=_range(0.0, 1e4, lo_open=True)),
    _spec("payload_mass_kg", "manipulator", "kg", "payload mass M_p", check=_range(0.0, 1e4)),
    _spec("link_length_m", "manipulator", "m", "effective length of the link L_l",
          check=_length),
    _spec("wire_offset_m", "manipulator", "m",
          "offset e of the wire from the link's centre line (its moment arm)", check=_small_length),
    _spec("link_inertia_kg_m2", "manipulator", "kg m^2",
          "moment of inertia I_l of the link (Table 5.3 prints kg m^4, decisions D2)",
          check=_range(0.0, 1e4, lo_open=True)),
    _spec("torsional_stiffness_N_m_per_rad", "manipulator", "N m/rad",
          "bias torsional spring K_theta", check=_range(0.0, 1e6)),
    _spec("damping_N_m_s_per_rad", "manipulator", "N m s/rad", "joint damping c",
          check=_range(0.0, 1e6)),
    _spec("gravity_m_per_s2", "manipulator", "m/s^2", "gravitational acceleration g",
          check=_range(0.0, 100.0)),
    _spec("unstretched_wire_length_m", "manipulator", "m",
          "unstretched length L_0 of the wire (Eq. 5.9)", check=_length),
    _spec("pulley_radius_m", "manipulator", "m", "radius R_p of pulleys 1 and 3",
          check=_small_length),
    _spec("initial_angle_rad", "manipulator", "rad",
          "initial link angle theta_0 from the horizontal, the spring's neutral angle",
          check=_range(-math.pi / 2, math.pi / 2)),
]

MAX_EXTENDS = 32  # presets a chain of ``extends`` may pass through
_SCHEMA: dict[str, ParamSpec] = {s.key: s for s in _SPECS}
SCHEMA: Mapping[str, ParamSpec] = MappingProxyType(_SCHEMA)  # a live view: groups register
GROUPS: list[str] = ["material", "model", "thermal", "electrical", "v_wire", "manipulator"]
SYSTEM_GROUPS: list[str] = ["v_wire", "manipulator"]  # one system's geometry each


def register_parameters(group: str, specs, shared: tuple[str, ...] = ()) -> None:
    """Add a system's preset table: ``group`` (``[dead_weight]``) with its keys (new ones,
    unit in the name) and the keys it ``shared`` with other systems (a wire's diameter, its
    initial temperature), which may then be written in that table too."""
    if group in GROUPS:
        raise ValueError(f"preset table [{group}] exists")
    for spec in specs:
        if spec.key in _SCHEMA:
            raise ValueError(f"preset key {spec.key} exists")
    for key in shared:
        old = _SCHEMA[key]
        _SCHEMA[key] = ParamSpec(old.key, old.group, old.unit, old.description, old.kind,
                                 old.required, old.check, old.choices, (*old.also_in, group))
    for spec in specs:
        _SCHEMA[spec.key] = ParamSpec(spec.key, group, spec.unit, spec.description, spec.kind,
                                      spec.required, spec.check, spec.choices, spec.also_in)
    GROUPS.append(group)
    SYSTEM_GROUPS.append(group)


def unregister_parameters(group: str) -> None:
    """Remove a table added by :func:`register_parameters` (for tests that add one)."""
    for key in [k for k, spec in _SCHEMA.items() if spec.group == group]:
        del _SCHEMA[key]
    for key, spec in list(_SCHEMA.items()):
        if group in spec.also_in:
            _SCHEMA[key] = ParamSpec(spec.key, spec.group, spec.unit, spec.description,
                                     spec.kind, spec.required, spec.check, spec.choices,
                                     tuple(g for g in spec.also_in if g != group))
    GROUPS.remove(group)
    SYSTEM_GROUPS.remove(group)


def param(key: str, unit: str, description: str, lo: float, hi: float, lo_open=False,
          required=False) -> ParamSpec:
    """A numeric preset key with its SI unit and plausible range (for a system's table)."""
    return _spec(key, "", unit, description, required=required,
                 check=_range(lo, hi, lo_open=lo_open))


def _coerce(spec: ParamSpec, value: Any, where: str) -> Any:
    if spec.kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ParameterError(where, spec.key, f"must be true or false, got {value!r}")
    if spec.kind is str:
        if not isinstance(value, str):
            raise ParameterError(where, spec.key, f"must be a string, got {value!r}")
        if spec.choices and value not in spec.choices:
            raise ParameterError(
                where, spec.key, f"unknown value {value!r}; valid: {', '.join(spec.choices)}"
            )
        return value
    if isinstance(value, bool):
        raise ParameterError(where, spec.key, f"must be a number, got {value!r}")
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ParameterError(where, spec.key, f"must be a number, got {value!r}") from None
    if not isinstance(value, int | float):
        raise ParameterError(where, spec.key, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(where, spec.key, f"must be finite, got {value!r}")
    if spec.check is not None:
        problem = spec.check(value)
        if problem:
            raise ParameterError(where, spec.key, problem)
    return value


def _check_relations(values: Mapping[str, Any], where: str) -> None:
    """Relations between keys that a physical material must satisfy."""
    if values["M_f_K"] >= values["M_s_K"]:
        raise ParameterError(
            where, "M_f_K",
            f"must be below M_s_K ({values['M_f_K']:g} K >= {values['M_s_K']:g} K)",
        )
    if values["A_s_K"] >= values["A_f_K"]:
        raise ParameterError(
            where, "A_s_K",
            f"must be below A_f_K ({values['A_s_K']:g} K >= {values['A_f_K']:g} K)",
        )
    if values["A_f_K"] <= values["M_s_K"]:
        # The derivation of Y1 (A.13) needs A_f > M_s for a positive threshold.
        raise ParameterError(
            where, "A_f_K",
            f"must exceed M_s_K for a positive hysteresis ({values['A_f_K']:g} K <= "
            f"{values['M_s_K']:g} K)",
        )
    if "D1_m" in values and "wire_length_m" in values and (
            values["D1_m"] >= 0.5 * values["wire_length_m"]):
        raise ParameterError(where, "D1_m", f"must be shorter than half the wire length "
                             f"({values['D1_m']:g} m >= {0.5 * values['wire_length_m']:g} m)")
    for pair in (("cv_A_J_per_m3K", "cv_M_J_per_m3K"), ("rho_A0_ohm_m", "rho_M0_ohm_m"),
                 ("h0_W_per_m2K", "h1_W_per_m2K3")):
        present = [k in values for k in pair]
        if any(present) and not all(present):
            missing, given = pair[present.index(False)], pair[present.index(True)]
            raise ParameterError(where, missing, f"missing value (needed with {given})")


@dataclass(frozen=True)
class Preset:
    """A validated parameter set. Index it by key: ``preset["E_A_Pa"]``."""

    name: str
    source: str
    citation: str
    description: str
    values: Mapping[str, Any]
    notes: tuple[str, ...] = ()
    origin: str = ""
    overridden: tuple[str, ...] = field(default=())
    # what a fitted preset records of its fit (``[calibration]`` of smasense calibrate: the
    # runs, the metrics, each value's standard error); never read as a parameter
    calibration: Mapping[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        try:
            return self.values[key]
        except KeyError:
            if key in SCHEMA:
                raise ParameterError(self.origin or self.name, key, "missing value") from None
            raise ParameterError(
                self.origin or self.name, key, f"unknown key{S.close_match(key, SCHEMA)}"
            ) from None

    def __contains__(self, key: str) -> bool:
        return key in self.values

    def get(self, key: str, default: Any = None) -> Any:
        return self.values.get(key, default)

    def require(self, keys: Iterable[str], purpose: str) -> None:
        """Raise one error naming the first missing key needed for ``purpose``."""
        for key in keys:
            if key not in self.values:
                raise ParameterError(
                    self.origin or self.name, key, f"missing value (needed by {purpose})"
                )

    def with_overrides(self, overrides: Mapping[str, Any], where: str = "override") -> Preset:
        """A new, validated preset with single values replaced."""
        if not overrides:
            return self
        values = dict(self.values)
        for key, value in overrides.items():
            if key not in SCHEMA:
                raise ParameterError(where, key, f"unknown key{S.close_match(key, SCHEMA)}")
            values[key] = _coerce(SCHEMA[key], value, where)
        _check_relations(values, where)
        return Preset(
            name=self.name, source=self.source, citation=self.citation,
            description=self.description, values=MappingProxyType(values), notes=self.notes,
            origin=self.origin, overridden=tuple(sorted(set(self.overridden) | set(overrides))),
            calibration=self.calibration,
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "citation": self.citation,
            "description": self.description,
            "notes": list(self.notes),
            "overridden": list(self.overridden),
            "values": {k: self.values[k] for k in SCHEMA if k in self.values},
            "units": {k: SCHEMA[k].unit for k in SCHEMA if k in self.values},
            **({"calibration": dict(self.calibration)} if self.calibration else {}),
        }


def _notes(value) -> str | None:
    if isinstance(value, str) or (isinstance(value, list)
                                  and all(isinstance(n, str) for n in value)):
        return None
    return "must be a string or a list of strings"


_META_SPEC = S.Table({
    "name": S.string(), "source": S.string(), "citation": S.string(), "description": S.string(),
    "notes": S.Field("any", check=_notes), "extends": S.string(),
})


def _parse(data: Mapping[str, Any], where: str, default_name: str, _depth: int = 0,
           folder: Path | None = None) -> Preset:
    """``folder``: where the file lies (an ``extends`` path is relative to it)."""
    try:
        meta = _META_SPEC.read(data.get("preset", {}), where, "preset")
    except InputError as exc:
        raise ParameterError(exc.source, exc.field, exc.problem) from None
    values: dict[str, Any] = {}
    calibration = data.get("calibration", {})
    if not isinstance(calibration, Mapping):
        raise ParameterError(where, "calibration", "must be a table (what smasense calibrate "
                             "records of its fit)")
    for group, table in data.items():
        if group in ("preset", "calibration"):
            continue
        if group not in GROUPS:
            raise ParameterError(where, group, f"unknown table{S.close_match(group, GROUPS)}; "
                                 f"valid: {', '.join(GROUPS)}")
        if not isinstance(table, Mapping):
            raise ParameterError(where, group, "must be a table of key = value")
        for key, value in table.items():
            spec = SCHEMA.get(key)
            if spec is None:
                raise ParameterError(where, f"{group}.{key}",
                                     f"unknown key{S.close_match(key, SCHEMA)}")
            if group not in spec.groups:
                raise ParameterError(where, f"{group}.{key}",
                                     f"belongs in table [{'] or ['.join(spec.groups)}]")
            values[key] = _coerce(spec, value, where)
    if "extends" in meta:
        # a preset that names a base takes every value of it that it does not set itself
        if _depth > MAX_EXTENDS:
            raise ParameterError(where, "preset.extends", f"more than {MAX_EXTENDS} presets "
                                 "extend each other (a loop?)")
        base = _load(_extended(meta["extends"], folder), _depth + 1)
        own = {g for g in data if g in SYSTEM_GROUPS}
        inherited = {k: v for k, v in base.values.items()
                     if not own or not set(SCHEMA[k].groups) <= set(SYSTEM_GROUPS)
                     or set(SCHEMA[k].groups) & own}  # not another system's geometry
        values = {**inherited, **values}
    for spec in SCHEMA.values():
        if spec.required and spec.key not in values:
            raise ParameterError(where, spec.key, "missing value")
    _check_relations(values, where)
    notes = meta.get("notes", ())
    if isinstance(notes, str):
        notes = (notes,)
    return Preset(
        name=str(meta.get("name", default_name)),
        source=str(meta.get("source", where)),
        citation=str(meta.get("citation", "")),
        description=str(meta.get("description", "")),
        values=MappingProxyType(values),
        notes=tuple(str(n) for n in notes),
        origin=where,
        calibration=MappingProxyType(dict(calibration)),
    )


def _extended(base_name: str, folder: Path | None) -> str:
    """What ``extends = base_name`` names: a shipped preset, or a file relative to the
    folder of the preset that names it."""
    if folder is None or base_name in _shipped() or Path(base_name).is_absolute():
        return base_name
    return str(folder / base_name)


def _read_toml(path: Path, where: str) -> Mapping[str, Any]:
    try:
        return S.read_toml(path, "preset file", source=where)
    except InputError as exc:
        raise ParameterError(exc.source, exc.field, exc.problem) from None


def _shipped() -> dict[str, Any]:
    return {
        entry.name[: -len(".toml")]: entry
        for entry in resources.files("smasense.presets").iterdir()
        if entry.name.endswith(".toml")
    }


def shipped_preset_names() -> list[str]:
    """The names of the presets that ship with smasense."""
    return sorted(_shipped())


def available_presets() -> list[Preset]:
    """Every shipped preset, sorted by name."""
    out = []
    for stem, entry in sorted(_shipped().items()):
        with resources.as_file(entry) as path:
            out.append(_parse(_read_toml(path, f"preset {stem}"), f"preset {stem}", stem))
    return out


def _load(text: str, depth: int = 0) -> Preset:
    shipped = _shipped()
    if text in shipped:
        with resources.as_file(shipped[text]) as path:
            return _parse(_read_toml(path, f"preset {text}"), f"preset {text}", text, depth)
    if text.endswith(".toml") or Path(text).exists():
        path = Path(text)
        if not path.is_file():
            raise ParameterError(text, None, "is a folder, not a preset file" if path.is_dir()
                                 else "no such preset file")
        return _parse(_read_toml(path, text), text, path.stem, depth, folder=path.parent)
    raise ParameterError(
        "preset", text,
        f"unknown preset{S.close_match(text, shipped)}; valid: {', '.join(sorted(shipped))} "
        "(or a path to a .toml file)",
    )


def preset_files(name_or_path: str | Path | None) -> list[Path]:
    """The user's files a preset reads: its own file and those its ``extends`` chain names
    (not the shipped presets), for a command to refuse an output that would overwrite one.
    A file that cannot be read ends the chain: loading the preset reports it."""
    files: list[Path] = []
    text = None if name_or_path is None else str(name_or_path)
    shipped = _shipped()
    while text is not None and text not in shipped and len(files) <= MAX_EXTENDS:
        path = Path(text)
        if not path.is_file() or any(path.resolve() == f.resolve() for f in files):
            break
        files.append(path)
        try:
            with path.open("rb") as fh:
                meta = tomllib.load(fh).get("preset", {})
        except (OSError, ValueError):
            break
        base = meta.get("extends") if isinstance(meta, Mapping) else None
        if not isinstance(base, str):
            break
        text = _extended(base, path.parent)
    return files


def load_preset(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Preset:
    """Load a shipped preset by name, or a user's TOML file by path, and apply overrides.

    A preset may name another in ``[preset] extends = "NAME"`` and set only what differs.
    An unknown name raises a :class:`ParameterError` that lists the valid names.
    """
    preset = name_or_path if isinstance(name_or_path, Preset) else _load(str(name_or_path))
    return preset.with_overrides(overrides or {})


def preset_from_values(name: str, values: Mapping[str, Any], where: str,
                       source: str = "", citation: str = "") -> Preset:
    """A validated preset from flat key = value pairs (e.g. recorded in a run file)."""
    tables: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        spec = SCHEMA.get(key)
        if spec is None:
            raise ParameterError(where, key, f"unknown key{S.close_match(key, SCHEMA)}")
        tables.setdefault(spec.group, {})[key] = value
    data = {"preset": {"name": name, "source": source or where, "citation": citation},
            **tables}
    return _parse(data, where, name)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` from the command line into a (key, raw value) pair."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ParameterError("set", text, "expected KEY=VALUE")
    if key not in SCHEMA:
        raise ParameterError("set", key, f"unknown key{S.close_match(key, SCHEMA)}")
    return key, value.strip()
