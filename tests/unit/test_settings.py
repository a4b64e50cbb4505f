"""Config fields declared once (slacbench.core.settings): validation, text parsing, reference
tables, and the estimator configs and the reference docs built on them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from slacbench.core.config import build_section
from slacbench.core.errors import InputError
from slacbench.core.settings import (
    Setting,
    SettingError,
    Settings,
    field_specs,
    parse,
    reference_table,
    replace_from_text,
    setting,
    validate,
)


class DemoError(InputError):
    """The demo config's own error."""


@dataclass(frozen=True)
class Demo(Settings):
    """A config using every supported kind of field."""

    settings_error = DemoError

    count: int = setting(10, low=1, doc="how many")
    limit: int = setting(20, low=1, high=100, doc="at most this many")
    ratio: float = setting(0.5, unit="1", low=0, high=1, low_open=True, doc="a fraction")
    gate: float = setting(0.0, low=0, allow_inf=True, doc="a gate | 0: none")
    offset: float = setting(-1.0, unit="m", doc="anywhere, but finite")
    mode: str = setting("fast", choices=("fast", "exact"), doc="how")
    path: str = setting("", doc="a file")
    on: bool = setting(True, doc="switch")
    indices: tuple[int, ...] = setting((), low=0, doc="update indices")
    delays: tuple[float, ...] = setting((0.1, 0.2), unit="s", low=0, doc="per-beam delays")
    seed: int | None = setting(None, low=0, doc="a seed, or none")
    scale: float | None = setting(None, low=0, low_open=True, doc="a scale, or none")

    def _check(self) -> None:
        if self.count > self.limit:
            raise DemoError(f"count ({self.count}) must be <= limit ({self.limit})")


@dataclass(frozen=True)
class Plain:
    """A plugin-style config: plain dataclass fields, no declarations."""

    blend: float = 0.2
    steps: int = 3
    on: bool = False
    name: str = "x"
    pairs: tuple[tuple[float, float], ...] = ()


# -- validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"count": 0}, "count must be >= 1, got 0"),
    ({"limit": 101}, "limit must be in [1, 100], got 101"),
    ({"ratio": 0.0}, "ratio must be in (0, 1], got 0.0"),
    ({"ratio": 1.5}, "ratio must be in (0, 1], got 1.5"),
    ({"ratio": math.nan}, "ratio must be finite and in (0, 1], got nan"),
    ({"offset": math.inf}, "offset must be finite, got inf"),
    ({"offset": -math.inf}, "offset must be finite, got -inf"),
    ({"gate": -1.0}, "gate must be >= 0, got -1.0"),
    ({"gate": math.nan}, "gate must be finite and >= 0, got nan"),
    ({"mode": "slow"}, "mode must be one of fast, exact, got 'slow'"),
    ({"count": 2.5}, "count must be an integer, got 2.5"),
    ({"count": True}, "count must be an integer, got True"),
    ({"count": "3"}, "count must be an integer, got '3'"),
    ({"ratio": "0.5"}, "ratio must be a number, got '0.5'"),
    ({"on": "yes"}, "on must be true or false, got 'yes'"),
    ({"on": 1}, "on must be true or false, got 1"),
    ({"path": 3}, "path must be a string, got 3"),
    ({"indices": (0, -1)}, "indices entries must be >= 0, got -1"),
    ({"indices": (math.inf,)}, "indices must be a tuple of int, got (inf,)"),
    ({"indices": "0,1"}, "indices must be a tuple of int, got '0,1'"),
    ({"indices": 3}, "indices must be a tuple of int, got 3"),
    ({"delays": (0.1, math.nan)}, "delays entries must be finite and >= 0, got nan"),
    ({"seed": -1}, "seed must be >= 0, got -1"),
    ({"scale": 0.0}, "scale must be > 0, got 0.0"),
    ({"count": 30}, "count (30) must be <= limit (20)"),
])
def test_a_value_breaking_its_declaration_is_one_line_naming_field_bound_and_value(
        kwargs, message):
    with pytest.raises(DemoError) as info:
        Demo(**kwargs)
    assert str(info.value) == message


def test_the_defaults_and_the_edges_of_the_bounds_are_accepted():
    Demo()
    Demo(count=1, limit=100, ratio=1.0, gate=math.inf, indices=(0,), seed=0, scale=1e-300)
    Demo(gate=0.0, delays=(), seed=None, scale=None, mode="exact", on=False)


def test_accepted_values_are_stored_in_their_normal_form():
    config = Demo(count=5.0, ratio=1, gate=np.float32(2.0), on=np.bool_(False),
                  indices=[np.int64(1), 2.0], delays=np.array([1, 2]), seed=np.int64(7))
    assert type(config.count) is int and config.count == 5
    assert type(config.ratio) is float and config.ratio == 1.0
    assert type(config.gate) is float
    assert config.on is False
    assert config.indices == (1, 2) and all(type(k) is int for k in config.indices)
    assert config.delays == (1.0, 2.0) and all(type(k) is float for k in config.delays)
    assert type(config.seed) is int
    assert hash(config) == hash(Demo(count=5, ratio=1.0, gate=2.0, on=False, indices=(1, 2),
                                     delays=(1.0, 2.0), seed=7))


def test_validate_can_raise_a_given_error_and_defaults_to_setting_error():
    @dataclass(frozen=True)
    class Unchecked:
        n: int = setting(1, low=1)

    bad = Unchecked(n=0)  # no Settings base: nothing validated on construction
    with pytest.raises(SettingError, match="n must be >= 1, got 0"):
        validate(bad)
    with pytest.raises(DemoError):
        validate(bad, DemoError)
    assert issubclass(SettingError, InputError)


def test_setting_refuses_bounds_with_choices_and_a_multiline_doc():
    with pytest.raises(TypeError):
        setting("a", choices=("a",), low=0)
    with pytest.raises(TypeError):
        setting(1, doc="one\ntwo")


def test_field_specs_read_types_from_annotations():
    kinds = {s.name: s.type_name for s in field_specs(Demo)}
    assert kinds == {"count": "int", "limit": "int", "ratio": "float", "gate": "float",
                     "offset": "float", "mode": "str", "path": "str", "on": "bool",
                     "indices": "tuple[int, ...]", "delays": "tuple[float, ...]",
                     "seed": "int | None", "scale": "float | None"}
    assert {s.name: s.type_name for s in field_specs(Plain)}["pairs"] == "other"
    assert field_specs(Plain)[0].setting == Setting()


def test_a_field_of_another_annotation_is_left_alone():
    @dataclass(frozen=True)
    class Nested(Settings):
        pairs: tuple[tuple[float, float], ...] = setting((), unit="m", doc="pairs")
        table: dict | None = None  # type: ignore[type-arg]

    assert Nested(pairs=((1.0, 2.0),), table={"a": 1}).pairs == ((1.0, 2.0),)


# -- parsing ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "text", "value"), [
    ("count", "12", 12),
    ("count", " 12 ", 12),
    ("ratio", "0.25", 0.25),
    ("ratio", "1e-3", 1e-3),
    ("ratio", "nan", "nan"),  # read; refused when the config is built
    ("gate", "inf", math.inf),
    ("mode", "exact", "exact"),
    ("mode", " exact ", "exact"),
    ("path", " a b ", " a b "),
    ("on", "true", True), ("on", "YES", True), ("on", "on", True), ("on", "1", True),
    ("on", "false", False), ("on", "No", False), ("on", "off", False), ("on", "0", False),
    ("indices", "0,5,9", (0, 5, 9)),
    ("indices", "0, 5,", (0, 5)),
    ("indices", "[0,5]", (0, 5)),
    ("indices", "(3)", (3,)),
    ("indices", "", ()),
    ("delays", "0.1,2", (0.1, 2.0)),
    ("seed", "none", None), ("seed", "None", None), ("seed", "4", 4),
    ("scale", "2.5", 2.5), ("scale", "NONE", None),
])
def test_parse_reads_each_declared_type(name, text, value):
    got = parse(Demo, name, text)
    if value == "nan":
        assert math.isnan(got)
    else:
        assert got == value and type(got) is type(value)
        if isinstance(value, tuple):
            assert all(type(a) is type(b) for a, b in zip(got, value, strict=True))


@pytest.mark.parametrize(("name", "text", "message"), [
    ("count", "abc", "setting 'count': cannot read 'abc' as int"),
    ("count", "1.5", "setting 'count': cannot read '1.5' as int"),
    ("ratio", "half", "setting 'ratio': cannot read 'half' as float"),
    ("on", "maybe", "setting 'on': cannot read 'maybe' as bool"),
    ("mode", "slow", "setting 'mode': cannot read 'slow' as one of fast, exact"),
    ("indices", "1.5", "setting 'indices': cannot read '1.5' as a comma-separated list of int"),
    ("indices", "inf", "setting 'indices': cannot read 'inf' as a comma-separated list of int"),
    ("delays", "a,b", "setting 'delays': cannot read 'a,b' as a comma-separated list of float"),
    ("seed", "x", "setting 'seed': cannot read 'x' as int"),
])
def test_a_text_that_does_not_read_names_the_key_and_type(name, text, message):
    with pytest.raises(DemoError) as info:
        parse(Demo, name, text)
    assert str(info.value) == message


def test_python_values_parse_as_their_text():
    assert parse(Demo, "on", True) is True
    assert parse(Demo, "indices", (1, 2)) == (1, 2)
    assert parse(Demo, "indices", [1, 2]) == (1, 2)
    assert parse(Demo, "ratio", 1) == 1.0
    assert parse(Demo, "seed", None) is None
    with pytest.raises(DemoError, match="cannot read '1.5' as int"):
        parse(Demo, "count", 1.5)


def test_replace_from_text_parses_validates_and_lists_valid_keys():
    config = replace_from_text(Demo(), {"count": "3", "indices": "1,2", "seed": "none"})
    assert (config.count, config.indices, config.seed) == (3, (1, 2), None)
    assert replace_from_text(config, {}) is config
    with pytest.raises(DemoError) as info:
        replace_from_text(Demo(), {"cont": "3"}, extra_keys=("preset",))
    assert str(info.value).startswith("unknown setting 'cont'; valid: count, delays, gate,")
    assert "preset" in str(info.value)
    with pytest.raises(DemoError, match="limit must be in"):
        replace_from_text(Demo(), {"limit": "0"})
    with pytest.raises(DemoError, match="count .* must be <= limit"):
        replace_from_text(Demo(), {"count": "50"})


def test_a_plain_dataclass_parses_from_its_annotations_without_bounds():
    config = replace_from_text(Plain(), {"blend": "7", "steps": "-2", "on": "yes", "name": "y"},
                               error=DemoError)
    assert config == Plain(blend=7.0, steps=-2, on=True, name="y")
    assert type(config.blend) is float
    with pytest.raises(DemoError, match="setting 'steps': cannot read 'x' as int"):
        replace_from_text(Plain(), {"steps": "x"}, error=DemoError)
    with pytest.raises(SettingError, match="unknown setting 'blnd'; valid: blend, name, on,"):
        replace_from_text(Plain(), {"blnd": "1"})
    # an annotation without a type of its own reads as a number where one reads
    assert parse(Plain, "pairs", "3") == 3


# -- build_section ------------------------------------------------------------------------------


def test_build_section_validates_toml_values_from_the_declarations():
    @dataclass(frozen=True)
    class Section(Settings):
        n_beams: int = setting(360, low=2, doc="beams")
        delays: tuple[float, ...] = setting((), unit="s", low=0, doc="delays")

    class SectionError(InputError):
        pass

    built = build_section(Section, {"n_beams": 4, "delays": [0, 0.5]}, "laser", SectionError)
    assert built == Section(n_beams=4, delays=(0.0, 0.5))
    with pytest.raises(SectionError, match=r"^\[laser\] n_beams must be >= 2, got 1$"):
        build_section(Section, {"n_beams": 1}, "laser", SectionError)
    with pytest.raises(SectionError, match=r"unknown key\(s\) in \[laser\]: beams"):
        build_section(Section, {"beams": 1}, "laser", SectionError)
    # a class with its own error class keeps its own message
    with pytest.raises(DemoError, match="^count must be >= 1, got 0$"):
        build_section(Demo, {"count": 0}, "demo", SectionError)


# -- reference tables ---------------------------------------------------------------------------


def test_reference_table_has_one_row_a_field_with_type_unit_default_bounds_and_doc():
    lines = reference_table(Demo).splitlines()
    assert lines[0] == "| setting | type | unit | default | allowed | meaning |"
    assert len(lines) == 2 + len(dataclasses.fields(Demo))
    rows = {line.split(" | ")[0][2:]: line for line in lines[2:]}
    assert rows["`count`"] == "| `count` | int |  | `10` | >= 1 | how many |"
    assert rows["`ratio`"] == "| `ratio` | float | 1 | `0.5` | in (0, 1], finite | a fraction |"
    assert rows["`gate`"] == ("| `gate` | float |  | `0.0` | >= 0, inf allowed | "
                              "a gate \\| 0: none |")
    assert rows["`mode`"] == "| `mode` | str |  | `fast` | one of fast, exact | how |"
    assert rows["`path`"] == '| `path` | str |  | `""` |  | a file |'
    assert rows["`on`"] == "| `on` | bool |  | `true` |  | switch |"
    assert rows["`indices`"] == ("| `indices` | tuple[int, ...] |  | `()` | each >= 0 | "
                                 "update indices |")
    assert rows["`delays`"] == ("| `delays` | tuple[float, ...] | s | `0.1,0.2` | "
                                "each >= 0, finite | per-beam delays |")
    assert rows["`seed`"] == ("| `seed` | int \\| None |  | `none` | >= 0, or none | "
                              "a seed, or none |")
