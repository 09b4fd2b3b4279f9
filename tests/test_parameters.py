"""Presets: shipped ones load and cite their source; bad ones fail with one clear error."""

from __future__ import annotations

import pytest

from smasense.errors import ParameterError
from smasense.material.constants import derive_constants, resolve_options
from smasense.parameters import SCHEMA, available_presets, load_preset

SHIPPED = {"branco-table2.1": "Table 2.1", "wire-table3.2": "Table 3.2",
           "wire-table4.3": "Table 4.3"}


def test_shipped_presets_load_with_their_sources():
    found = {p.name: p.source for p in available_presets()}
    for name, source in SHIPPED.items():
        assert found[name] == source
    assert "flexinol-isobaric" in found


def test_table_values_are_in_si_units():
    p = load_preset("wire-table4.3")
    assert p["E_A_Pa"] == 75e9 and p["C_A_Pa_per_K"] == 12e6 and p["H"] == 0.034
    assert p["n1"] == 2 and p["n2"] == 10 and p["n3"] == 5 and p["n4"] == 2
    assert p["rho_A1_ohm_m_per_K"] == 1.43e-9 and p["latent_heat_J_per_kg"] == 5000.0
    t21 = load_preset("branco-table2.1")
    assert t21["C_M_Pa_per_K"] == 7e6  # D2: 7 MPa/K, not 7e6 MPa/K
    for key in p.values:
        assert key in SCHEMA


def test_overrides_replace_single_values_and_are_validated():
    p = load_preset("wire-table4.3", {"H": "0.04", "gamma": 3})
    assert p["H"] == 0.04 and p["gamma"] == 3.0
    assert set(p.overridden) == {"H", "gamma"}
    assert load_preset("wire-table4.3")["H"] == 0.034  # the shipped preset is untouched


def _write(tmp_path, body: str):
    path = tmp_path / "mine.toml"
    base = load_preset("wire-table4.3")
    lines = ["[preset]", 'name = "mine"', 'source = "my rig"', "[material]"]
    for key, value in base.values.items():
        if SCHEMA[key].group == "material":
            lines.append(f"{key} = {value!r}")
    text = "\n".join(lines) + "\n"
    path.write_text(body(text) if callable(body) else text + body)
    return path


def test_user_toml_loads(tmp_path):
    path = _write(tmp_path, "")
    p = load_preset(str(path))
    assert p.name == "mine" and p.source == "my rig"
    assert p["E_M_Pa"] == 28e9


@pytest.mark.parametrize(
    "mutate,key,fragment",
    [
        (lambda t: t.replace("E_A_Pa = 75000000000.0", "E_A_Pa = -75e9"), "E_A_Pa",
         "must lie in [1e+08, 1e+13], got -7.5e+10"),
        (lambda t: t.replace("M_f_K = 305.0", "M_f_K = 330.0"), "M_f_K", "below M_s_K"),
        (lambda t: t + "E_X_Pa = 1.0\n", "E_X_Pa", "unknown key"),
        (lambda t: t.replace("H = 0.034\n", ""), "H", "missing value"),
        (lambda t: t.replace("H = 0.034", 'H = "large"'), "H", "must be a number"),
        (lambda t: t + "[thermals]\nh0 = 1\n", "thermals", "unknown table"),
        (lambda t: t.replace("[material]", "[material\n"), None, "malformed TOML"),
    ],
)
def test_bad_presets_fail_with_one_error_naming_the_key(tmp_path, mutate, key, fragment):
    path = _write(tmp_path, mutate)
    with pytest.raises(ParameterError) as err:
        load_preset(str(path))
    msg = str(err.value)
    assert "\n" not in msg
    assert str(path) in msg
    if key:
        assert key in msg
    assert fragment in msg


def test_unknown_preset_lists_valid_names():
    with pytest.raises(ParameterError) as err:
        load_preset("wire-table4.4")
    msg = str(err.value)
    for name in SHIPPED:
        assert name in msg
    assert "did you mean 'wire-table4.3'" in msg


def test_bad_override_names_key():
    with pytest.raises(ParameterError, match="A_s_K.*below A_f_K"):
        load_preset("wire-table4.3", {"A_s_K": 400.0})
    with pytest.raises(ParameterError, match="unknown key"):
        load_preset("wire-table4.3", {"modulus": 1.0})


def test_option_combinations():
    p = load_preset("wire-table4.3")
    assert resolve_options(p, "boyd-lagoudas") == ("boyd-lagoudas", "polynomial", "constant")
    assert resolve_options(p, "modified") == ("modified", "smooth", "exponential")
    assert resolve_options(p, "branco", "cosine") == ("branco", "cosine", "branco")
    with pytest.raises(ParameterError, match="^model: lagoudas"):  # the library's parameter
        resolve_options(p, "lagoudas")
    with pytest.raises(ParameterError, match="constant threshold"):
        resolve_options(p, "boyd-lagoudas", yield_function="linear")
    with pytest.raises(ParameterError, match="n1"):
        derive_constants(load_preset("branco-table2.1"), "modified", "smooth")
