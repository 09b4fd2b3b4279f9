"""The preset a calibration writes: it ``extends`` the base, sets each fitted value (and the
chosen model form, the stroke tolerance) and records the fit in ``[calibration]`` -- the
runs, the standard errors, the parameters fixed as not identifiable, the correlations and
the metrics (docs/calibration.md)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..fileio import write_text_atomic
from ..parameters import SCHEMA, SYSTEM_GROUPS, Preset, shipped_preset_names


def toml_safe(obj):
    """TOML has no null: numpy scalars to Python, a non-finite float to "unbounded"
    (infinite: the data cannot see it) or "undefined" (NaN)."""
    if isinstance(obj, float | np.floating):
        x = float(obj)
        return x if math.isfinite(x) else ("undefined" if math.isnan(x) else "unbounded")
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return toml_safe(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [toml_safe(v) for v in obj]
    return obj


def _extends(base: Preset, base_name: str, out: Path) -> str:
    """How the new file names its base: a shipped name, else a path relative to it."""
    if base_name in shipped_preset_names():
        return base_name
    target = Path(base.origin if Path(base.origin).is_file() else base_name).resolve()
    return os.path.relpath(target, out.resolve().parent)


def _significant(x: float, se: float | None = None) -> float:
    """The value to the digits its standard error makes meaningful (and two more)."""
    if se is None or not math.isfinite(se) or se <= 0 or x == 0:
        return float(f"{x:.8g}")
    digits = max(4, int(math.ceil(math.log10(abs(x) / se))) + 3)
    return float(f"{x:.{min(digits, 12)}g}")


def _table_of(key: str, base: Preset) -> str:
    """The table a key is written in: of a key two systems share (the wire's diameter), the
    base's system's, since a file with another system's table drops the base's geometry."""
    spec = SCHEMA[key]
    if len(spec.groups) > 1:
        own = [g for g in spec.groups if g in SYSTEM_GROUPS and any(
            SCHEMA[k].groups == (g,) for k in base.values)]
        if own:
            return own[0]
    return spec.group


def preset_document(result, base_name: str, out: Path, command: str = "") -> dict:
    """The TOML document of a calibrated preset."""
    s = result.summary
    base = result.base
    tables: dict[str, dict] = {}
    changed = dict(s.values)
    for key in s.extra.get("tied", {}):
        changed[key] = result.preset[key]
    for key in ("delta_cv_in_theta", "stroke_tolerance"):
        if key in result.preset and result.preset.get(key) != base.get(key):
            changed[key] = result.preset[key]
    for key, value in changed.items():
        group = _table_of(key, base)
        if isinstance(value, float):
            tied_to = s.extra.get("tied", {}).get(key, key)
            value = _significant(value, s.std_errors.get(tied_to))
        tables.setdefault(group, {})[key] = value
    runs = [r.source for r in getattr(result, "runs", None) or result.tests]
    fitted = ", ".join(f"{k} = {result.preset[k]:.6g} ± {s.std_errors[k]:.2g}"
                       for k in s.values)
    notes = [f"Fitted by smasense calibrate to {', '.join(runs)} (1 standard error): "
             f"{fitted}."]
    if s.not_identifiable:
        notes.append("Not identifiable from these runs, kept at the base values: "
                     + ", ".join(s.not_identifiable) + ".")
    keys = list(s.values)
    corr = np.round(s.correlation, 4).tolist() if keys else []
    calibration = {
        "base": base_name,
        "runs": runs,
        "command": command,
        "smasense": result.metrics.get("smasense", ""),
        "fitted": keys,
        "std_error": {k: float(f"{v:.4g}") if math.isfinite(v) else v
                      for k, v in s.std_errors.items()},
        "not_identifiable": {k: float(f"{v:.4g}") if math.isfinite(v) else v
                             for k, v in s.not_identifiable.items()},
        "fixed_at_base": {k: v for k, v in s.fixed.items()},
        "model_forms": result.forms,
        "tied": dict(s.extra.get("tied", {})),
        "correlation": {"keys": keys, "matrix": corr},
        "singular_values": [float(f"{v:.4g}") for v in s.singular_values],
        "metrics": {k: v for k, v in result.metrics.items() if k not in ("runs", "tests")},
        "run_metrics": result.metrics.get("runs") or result.metrics.get("tests", []),
    }
    name = out.stem
    tool = "smasense calibrate-material" if hasattr(result, "tests") else "smasense calibrate"
    notes[0] = notes[0].replace("smasense calibrate", tool, 1)
    return {"preset": {"name": name, "extends": _extends(base, base_name, out),
                       "source": tool,
                       "description": f"{base.name} fitted to {', '.join(runs)}",
                       "notes": notes},
            **tables, "calibration": toml_safe(calibration)}


def write_preset(result, base_name: str, out: str | Path, command: str = "") -> Path:
    import tomli_w

    out = Path(out)
    write_text_atomic(out, tomli_w.dumps(preset_document(result, base_name, out, command)))
    return out
