"""Scenario files: parsing, one-line errors with line numbers, defaults, overrides, round trip."""

from __future__ import annotations

import math
import re
import textwrap
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qcm_jax.config import (
    ConfigError,
    Field,
    bundled_scenario,
    default_scenario,
    format_scenario,
    load_scenario,
    merge,
    validate_scenario,
)

# An example schema with the sections and keys of data/paper.toml; the real one belongs to
# qcm_jax.scenario.
SCHEMA = {
    "vehicle": {
        "sprung_mass": Field("float", 250.0, "sprung mass m_s, kg", gt=0),
        "unsprung_mass": Field("float", 40.0, "unsprung mass m_p, kg", gt=0),
        "tyre_stiffness": Field("float", 200000.0, "tyre stiffness k_p, N/m", gt=0),
        "tyre_damping": Field("float", 0.0, "tyre damping b_p, N s/m", minimum=0),
        "g": Field("float", 10.0, "gravity, m/s^2", gt=0),
    },
    "road": {
        "k": Field("int", 2, "eq. 15 class constant K", minimum=1, maximum=9),
        "iso_class": Field(
            "str", "", "ISO 8608 class A..H; empty = use k", choices=("", *"ABCDEFGH")
        ),
        "length": Field("float", 250.0, "road length L, m", gt=0),
        "n_max": Field("float", 4.0, "max spatial frequency, cycles/m", gt=0),
        "n0": Field("float", 0.1, "reference spatial frequency, cycles/m", gt=0),
    },
    "simulation": {
        "speed": Field("float", 30.0, "speed, m/s", gt=0),
        "dt": Field("float", 0.001, "time step, s", gt=0),
        "method": Field("str", "time", "time|spectral", choices=("time", "spectral")),
        "hold": Field("str", "foh", "foh|zoh", choices=("foh", "zoh")),
        "transient": Field("str", "include", "include|discard", choices=("include", "discard")),
        "settle_time": Field("float", 2.0, "s", minimum=0),
        "seed": Field("int", 0, "first road seed", minimum=0),
        "seeds": Field("int", 1, "number of road seeds", minimum=1),
        "x64": Field("bool", False, "compute in float64"),
        "comfort": Field(
            "str", "unweighted", "unweighted|weighted", choices=("unweighted", "weighted")
        ),
    },
    "design": {
        "fn": Field("float_list", [1.0], "natural frequency, Hz", gt=0),
        "xi": Field("float_list", [0.2], "damping ratio, -", gt=0),
        "ks": Field("float_list", [], "stiffness, N/m", gt=0),
        "bs": Field("float_list", [], "damping, N s/m", minimum=0),
    },
    "optimize": {
        "pop": Field("int", 100, "population", minimum=2),
        "generations": Field("int", 100, "generations", minimum=1),
        "ga_seed": Field("int", 0, "GA seed", minimum=0),
        "fn_min": Field("float", 1.0, "Hz", gt=0),
        "fn_max": Field("float", 4.0, "Hz", gt=0),
        "xi_min": Field("float", 0.1, "-", gt=0),
        "xi_max": Field("float", 0.9, "-", gt=0),
    },
}


def write(tmp_path, text, name="scenario.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def error_of(tmp_path, text, name="scenario.toml"):
    path = write(tmp_path, text, name)
    with pytest.raises(ConfigError) as info:
        load_scenario(path, SCHEMA)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    return message


# ---- the shipped file ------------------------------------------------------------------------


def test_paper_toml_loads_with_every_key_given():
    from qcm_jax.scenario import SCHEMA

    path = bundled_scenario("paper")
    values = load_scenario(path, SCHEMA)
    # Every schema key is written in the file (none left to defaults), checked with tomllib.
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    assert {s: set(v) for s, v in raw.items()} == {s: set(v) for s, v in SCHEMA.items()}
    # Table 4 and eqs. 17-18.
    assert values["vehicle"]["sprung_mass"] == 250.0
    assert values["vehicle"]["unsprung_mass"] == 40.0
    assert values["vehicle"]["tyre_stiffness"] == 200000.0
    assert values["road"]["k"] == 2.0
    assert values["road"]["length"] == 250.0
    assert values["simulation"]["speed"] == 30.0
    assert (values["optimize"]["fn_min"], values["optimize"]["fn_max"]) == (1.0, 4.0)
    assert (values["optimize"]["xi_min"], values["optimize"]["xi_max"]) == (0.1, 0.9)
    assert values["design"]["ks"] == []


def test_bundled_scenario_unknown_name_lists_available():
    with pytest.raises(ConfigError, match="available: .*paper"):
        bundled_scenario("nope")


# ---- defaults and types ----------------------------------------------------------------------


def test_defaults_filled_and_int_promoted_to_float(tmp_path):
    path = write(
        tmp_path,
        """
        [simulation]
        speed = 20
        [design]
        fn = [1, 2.5]
    """,
    )
    values = load_scenario(path, SCHEMA)
    assert values["simulation"]["speed"] == 20.0
    assert type(values["simulation"]["speed"]) is float
    assert values["design"]["fn"] == [1.0, 2.5]
    assert all(type(v) is float for v in values["design"]["fn"])
    # Everything else at its default.
    expected = default_scenario(SCHEMA)
    expected["simulation"]["speed"] = 20.0
    expected["design"]["fn"] = [1.0, 2.5]
    assert values == expected


def test_empty_file_gives_defaults(tmp_path):
    assert load_scenario(write(tmp_path, ""), SCHEMA) == default_scenario(SCHEMA)


def test_defaults_are_fresh_lists():
    a = default_scenario(SCHEMA)
    a["design"]["fn"].append(9.0)
    assert default_scenario(SCHEMA)["design"]["fn"] == [1.0]


def test_integral_float_accepted_for_int(tmp_path):
    path = write(tmp_path, "[simulation]\nseeds = 4.0\n")
    value = load_scenario(path, SCHEMA)["simulation"]["seeds"]
    assert value == 4 and type(value) is int


# ---- error messages --------------------------------------------------------------------------


def test_wrong_type_names_file_line_key_value(tmp_path):
    message = error_of(
        tmp_path,
        """
        # comment
        [vehicle]
        sprung_mass = 250.0

        [road]
        length = 250.0
        k = "two"
    """,
        name="paper.toml",
    )
    assert re.fullmatch(
        r".*paper\.toml:7: road\.k = \"two\": expected an integer in \[1, 9\]", message
    ), message


def test_string_for_float(tmp_path):
    message = error_of(tmp_path, '[simulation]\nspeed = "fast"\n')
    assert message.endswith(':2: simulation.speed = "fast": expected a number > 0'), message


def test_bool_is_not_a_number(tmp_path):
    message = error_of(tmp_path, "[simulation]\n\nspeed = true\n")
    assert ":3: simulation.speed = true: expected a number" in message


def test_number_is_not_a_bool(tmp_path):
    message = error_of(tmp_path, "[simulation]\nx64 = 1\n")
    assert ":2: simulation.x64 = 1: expected true or false" in message


def test_non_integral_float_for_int(tmp_path):
    message = error_of(tmp_path, "[simulation]\nseeds = 2.5\n")
    assert ":2: simulation.seeds = 2.5: expected an integer >= 1" in message


@pytest.mark.parametrize("token", ["nan", "inf", "-inf", "+nan"])
def test_nan_and_inf_rejected(tmp_path, token):
    message = error_of(tmp_path, f"[vehicle]\ng = {token}\n")
    assert ":2: vehicle.g = " in message and "finite" in message


def test_out_of_range(tmp_path):
    message = error_of(tmp_path, "[road]\nlength = -5.0\n")
    assert message.endswith(":2: road.length = -5.0: expected a number > 0"), message
    message = error_of(tmp_path, "[road]\nk = 12\n")
    assert message.endswith(":2: road.k = 12: expected an integer in [1, 9]"), message
    message = error_of(tmp_path, "[vehicle]\ntyre_damping = -1\n")
    assert message.endswith(":2: vehicle.tyre_damping = -1: expected a number >= 0"), message


def test_exclusive_bound_excludes_the_bound(tmp_path):
    error_of(tmp_path, "[simulation]\ndt = 0.0\n")
    assert load_scenario(write(tmp_path, "[vehicle]\ntyre_damping = 0.0\n"), SCHEMA)


def test_not_a_choice_suggests(tmp_path):
    message = error_of(tmp_path, '[simulation]\nmethod = "spectrl"\n')
    assert ':2: simulation.method = "spectrl": expected one of "time", "spectral"' in message
    assert message.endswith('did you mean "spectral"?'), message


def test_list_element_error_names_index(tmp_path):
    message = error_of(tmp_path, '[design]\nxi = [0.2, "a", 0.3]\n')
    assert message.endswith(':2: design.xi[1] = "a": expected a number > 0'), message
    message = error_of(tmp_path, "[design]\nfn = [1.0, -2.0]\n")
    assert ":2: design.fn[1] = -2.0: expected a number > 0" in message


def test_scalar_for_list(tmp_path):
    message = error_of(tmp_path, "[design]\nfn = 1.5\n")
    assert ":2: design.fn = 1.5: expected a list" in message


def test_unknown_top_level_key_suggests_section(tmp_path):
    message = error_of(tmp_path, "# one\n# two\nvehicel = 3\n")
    assert message.endswith(":3: unknown key 'vehicel' in [top level]; did you mean 'vehicle'?")


def test_unknown_section_suggests(tmp_path):
    message = error_of(tmp_path, "[vehicle]\ng = 9.81\n\n[simulaton]\nspeed = 3.0\n")
    assert message.endswith(":4: unknown section [simulaton]; did you mean [simulation]?"), message


def test_unknown_key_suggests(tmp_path):
    message = error_of(tmp_path, "[simulation]\nspeed = 3.0\nsped = 4.0\n")
    assert message.endswith(":3: unknown key 'sped' in [simulation]; did you mean 'speed'?")


def test_key_in_wrong_section_says_where_it_belongs(tmp_path):
    message = error_of(tmp_path, "[road]\nspeed = 3.0\n")
    assert message.endswith(":2: unknown key 'speed' in [road]; it belongs in [simulation]")
    message = error_of(tmp_path, "seeds = 3\n")
    assert message.endswith(":1: unknown key 'seeds' in [top level]; it belongs in [simulation]")


def test_unknown_key_without_close_match_has_no_suggestion(tmp_path):
    message = error_of(tmp_path, "[road]\nzzzzzz = 1\n")
    assert message.endswith(":2: unknown key 'zzzzzz' in [road]"), message


def test_section_given_as_value(tmp_path):
    message = error_of(tmp_path, "vehicle = 3\n")
    assert message.endswith(":1: vehicle = 3: expected a [vehicle] table"), message


def test_line_numbers_for_dotted_keys_and_inline_tables(tmp_path):
    message = error_of(tmp_path, "# a\nsimulation.speed = -1.0\n")
    assert ":2: simulation.speed = -1.0" in message
    message = error_of(tmp_path, "# one\n\nroad = { k = 0 }\n")
    assert ":3: road.k = 0" in message


def test_toml_syntax_error_is_one_line_with_position(tmp_path):
    message = error_of(tmp_path, "[road]\nk = 2\nlength = = 3\n")
    assert "invalid TOML" in message and "line 3" in message


def test_duplicate_key_is_a_toml_error(tmp_path):
    message = error_of(tmp_path, "[road]\nk = 2\nk = 3\n")
    assert "invalid TOML" in message


def test_missing_file(tmp_path):
    path = tmp_path / "missing.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(path, SCHEMA)
    assert str(info.value) == f"{path}: no such file"


def test_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'[road]\nname = "\xff"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_scenario(path, SCHEMA)


def test_config_error_is_value_error():
    assert issubclass(ConfigError, ValueError)


# ---- Field -----------------------------------------------------------------------------------


def test_field_rejects_bad_kind_and_bad_default():
    with pytest.raises(ValueError, match="kind"):
        Field("double", 1.0)
    with pytest.raises(ValueError, match="default"):
        Field("float", -1.0, gt=0)
    with pytest.raises(ValueError, match="default"):
        Field("str", "x", choices=("a", "b"))


def test_field_is_frozen():
    field = Field("int", 1)
    with pytest.raises(AttributeError):
        field.default = 2  # type: ignore[misc]


# ---- merge -----------------------------------------------------------------------------------


def test_flags_override_file_and_none_means_not_given(tmp_path):
    from_file = load_scenario(write(tmp_path, "[simulation]\nspeed = 20.0\nseeds = 3\n"), SCHEMA)
    merged = merge(
        from_file,
        {"simulation": {"speed": 25.0, "seeds": None, "method": "spectral"}, "road": None},
        schema=SCHEMA,
    )
    assert merged["simulation"]["speed"] == 25.0  # flag wins
    assert merged["simulation"]["seeds"] == 3  # flag not given: file wins
    assert merged["simulation"]["method"] == "spectral"
    assert merged["road"] == from_file["road"]
    assert from_file["simulation"]["speed"] == 20.0  # input untouched


def test_merge_does_not_share_lists():
    base = default_scenario(SCHEMA)
    merged = merge(base, {"design": {"fn": [2.0, 3.0]}})
    merged["design"]["xi"].append(0.5)
    assert base["design"]["xi"] == [0.2]


def test_merge_validates_with_schema():
    base = default_scenario(SCHEMA)
    with pytest.raises(ConfigError) as info:
        merge(base, {"simulation": {"speed": -1.0}}, schema=SCHEMA)
    assert str(info.value) == "command line: simulation.speed = -1.0: expected a number > 0"
    with pytest.raises(ConfigError, match=r"unknown key 'sped' in \[simulation\]; did you mean"):
        merge(base, {"simulation": {"sped": 1.0}}, schema=SCHEMA)
    with pytest.raises(ConfigError, match=r"unknown section \[simulaton\]"):
        merge(base, {"simulaton": {"speed": 1.0}})
    assert merge(base, {"design": {"fn": (1, 2)}}, schema=SCHEMA)["design"]["fn"] == [1.0, 2.0]


def test_validate_scenario_on_parsed_dict():
    values = validate_scenario({"road": {"k": 3}}, SCHEMA, source="inline")
    assert values["road"]["k"] == 3
    with pytest.raises(ConfigError, match=r"^inline: road\.k = 0: "):
        validate_scenario({"road": {"k": 0}}, SCHEMA, source="inline")


# ---- format_scenario round trip --------------------------------------------------------------


def test_format_is_valid_toml_and_round_trips_defaults(tmp_path):
    values = default_scenario(SCHEMA)
    text = format_scenario(values, SCHEMA, header="effective settings\nsecond line")
    assert tomllib.loads(text) == values
    assert "# sprung mass m_s, kg" in text
    assert load_scenario(write(tmp_path, text), SCHEMA) == values


def test_format_round_trips_paper(tmp_path):
    from qcm_jax.scenario import SCHEMA as REAL

    values = load_scenario(bundled_scenario("paper"), REAL)
    assert load_scenario(write(tmp_path, format_scenario(values)), REAL) == values


_finite_pos = st.floats(min_value=1e-300, max_value=1e300, allow_nan=False, allow_infinity=False)
_text = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",)), max_size=20
)  # surrogates cannot be encoded in UTF-8 at all


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    speed=_finite_pos,
    dt=st.floats(min_value=1e-9, max_value=1.0),
    seed=st.integers(min_value=0, max_value=2**63 - 1),
    x64=st.booleans(),
    fn=st.lists(_finite_pos, max_size=5),
    method=st.sampled_from(["time", "spectral"]),
)
def test_round_trip_property(tmp_path, speed, dt, seed, x64, fn, method):
    values = merge(
        default_scenario(SCHEMA),
        {
            "simulation": {"speed": speed, "dt": dt, "seed": seed, "x64": x64, "method": method},
            "design": {"fn": fn},
        },
        schema=SCHEMA,
    )
    text = format_scenario(values)
    assert load_scenario(write(tmp_path, text), SCHEMA) == values


@settings(max_examples=100, deadline=None)
@given(text=_text, key=_text.filter(lambda k: k and k != "plain"))
def test_strings_and_keys_round_trip_through_tomllib(text, key):
    # Strings and quoted keys with quotes, backslashes, control characters and DEL.
    rendered = format_scenario({"s": {key: text, "plain": [1.5, -0.0, 1e-300, 2]}})
    parsed = tomllib.loads(rendered)
    assert parsed == {"s": {key: text, "plain": [1.5, -0.0, 1e-300, 2]}}
    assert math.copysign(1.0, parsed["s"]["plain"][1]) == -1.0


def test_merge_accepts_numpy_scalars():
    import numpy as np

    merged = merge(
        default_scenario(SCHEMA),
        {"simulation": {"seeds": np.int64(3), "x64": np.bool_(True), "speed": np.float32(2.5)}},
        schema=SCHEMA,
    )
    assert merged["simulation"]["seeds"] == 3 and type(merged["simulation"]["seeds"]) is int
    assert merged["simulation"]["x64"] is True
    assert merged["simulation"]["speed"] == 2.5 and type(merged["simulation"]["speed"]) is float


def test_the_default_settings_build_the_librarys_default_scenario():
    # One set of physical defaults: the settings a bare command line starts from build the
    # Scenario() of the Python API (Table 4, eq. 15), field by field.
    from qcm_jax.scenario import build_scenario, defaults
    from qcm_jax.types import Scenario

    assert build_scenario(defaults()) == Scenario()
