"""Config fields declared once (slacbench.core.settings): validation, text parsing, reference
tables, and the estimator configs and the reference docs built on them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from slacbench.core.config import build_section, read_table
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


def test_bounds_on_a_str_or_bool_field_are_a_declaration_error():
    @dataclass(frozen=True)
    class Wrong:
        name: str = setting("a", low=0)

    with pytest.raises(TypeError, match="Wrong.name: a str setting has no bounds"):
        field_specs(Wrong)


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


def _count_or_list(value):
    """A count n as the indices 0..n-1, a list as it is (the converter of Tabled.seeds)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return tuple(range(value))
    if isinstance(value, list):
        return tuple(value)
    raise InputError("seeds must be a count or a list")


class TableError(InputError):
    pass


@dataclass(frozen=True)
class Tabled(Settings):
    settings_error = TableError
    name: str = setting(doc="what it is called")
    seeds: tuple[int, ...] = setting((0,), low=0, convert=_count_or_list,
                                     type_text="int or list of int", doc="a count or seeds")
    on: bool = setting(True, doc="switch")


def test_a_declared_converter_reads_the_tables_form_and_the_declaration_checks_the_result():
    assert read_table(Tabled, {"name": "a", "seeds": 3}, "[t]", TableError).seeds == (0, 1, 2)
    assert read_table(Tabled, {"name": "a", "seeds": [4, 2]}, "[t]").seeds == (4, 2)
    assert read_table(Tabled, {"name": "a"}, "[t]").seeds == (0,)  # the default as it is
    assert build_section(Tabled, {"name": "a", "seeds": 2}, "t").seeds == (0, 1)
    with pytest.raises(TableError, match=r"^\[t\]: seeds entries must be >= 0, got -1$"):
        read_table(Tabled, {"name": "a", "seeds": [-1]}, "[t]", TableError)
    with pytest.raises(TableError, match=r"^\[t\]: seeds must be a count or a list$"):
        read_table(Tabled, {"name": "a", "seeds": "x"}, "[t]", TableError)
    spec = {s.name: s for s in field_specs(Tabled)}
    assert spec["seeds"].type_name == "int or list of int" and spec["on"].type_name == "bool"
    assert "| `seeds` | int or list of int |  | `0` | each >= 0 |" in reference_table(Tabled)
    assert Tabled(name="a") == Tabled(name="a", seeds=(0,))  # the converter is no value


def test_read_table_lists_the_valid_keys_in_declaration_order_and_names_a_missing_one():
    with pytest.raises(TableError, match=r"^unknown key\(s\) in study 'a': colour, sede; "
                                         r"valid: name, seeds, on$"):
        read_table(Tabled, {"name": "a", "sede": 1, "colour": 2}, "study 'a'", TableError)
    with pytest.raises(TableError, match=r"^\[t\]: name is required \(what it is called\)$"):
        read_table(Tabled, {}, "[t]", TableError)
    with pytest.raises(TableError, match=r"^\[t\] must be a table$"):
        read_table(Tabled, [1], "[t]", TableError)
    with pytest.raises(TableError, match=r"^\[t\]: on must be true or false, got 'no'$"):
        read_table(Tabled, {"name": "a", "on": "no"}, "[t]", TableError)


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


# -- the estimator configs ----------------------------------------------------------------------


def _builtin_config_classes():
    from slacbench.estimators.gtsam_smoothers import SmootherConfig
    from slacbench.estimators.range_init import RangeInitConfig
    from slacbench.eval.reference import estimator_sections

    return [cls for _, cls in estimator_sections()] + [SmootherConfig, RangeInitConfig]


def test_every_builtin_config_field_is_declared_with_a_doc():
    for cls in _builtin_config_classes():
        for spec in field_specs(cls):
            assert spec.kind != "other", (cls.__name__, spec.name)
            assert spec.setting.doc, f"{cls.__name__}.{spec.name} has no doc"
            assert "\n" not in spec.setting.doc


def test_every_builtin_config_default_and_preset_passes_its_own_declarations():
    for cls in _builtin_config_classes():
        configs = [cls(), *getattr(cls, "presets", dict)().values()]
        for config in configs:
            validate(config)
            assert dataclasses.replace(config) == config


@pytest.mark.parametrize(("overrides", "message"), [
    ({"particles_min": "0"}, "particles_min must be >= 2, got 0"),
    ({"particles_min": "abc"}, "setting 'particles_min': cannot read 'abc' as int"),
    ({"resample_threshold": "nan"}, "resample_threshold must be finite and in (0, 1], got nan"),
    ({"kld_bin_xy": "inf"}, "kld_bin_xy must be finite and > 0, got inf"),
    ({"resampler": "bogus"}, "setting 'resampler': cannot read 'bogus' as one of multinomial, "
                             "residual, stratified, systematic"),
    ({"cloud_updates": "0,-1"}, "cloud_updates entries must be >= 0, got -1"),
    ({"particles_min": "300", "particles_max": "200"},
     "sir needs 2 <= particles_min <= particles_max, got 300 > 200"),
])
def test_sir_overrides_are_checked_from_the_declarations(overrides, message):
    from slacbench.estimators.base import ConfigError, apply_overrides
    from slacbench.estimators.sir import SIRConfig

    with pytest.raises(ConfigError) as info:
        apply_overrides(SIRConfig(), overrides)
    assert str(info.value) == message


def test_an_unknown_override_lists_the_valid_keys_and_preset():
    from slacbench.estimators.base import ConfigError, apply_overrides
    from slacbench.estimators.mcl import MCLConfig

    with pytest.raises(ConfigError) as info:
        apply_overrides(MCLConfig(), {"max_particle": "10"})
    message = str(info.value)
    assert message.startswith("unknown setting 'max_particle'; valid: alpha1, alpha2,")
    names = message.split("valid: ")[1].split(", ")
    assert names == sorted([s.name for s in field_specs(MCLConfig)] + ["preset"])


def test_presets_start_the_overrides_and_keep_working():
    from slacbench.estimators.base import ConfigError, apply_overrides
    from slacbench.estimators.mcl import PRESETS as MCL_PRESETS
    from slacbench.estimators.mcl import MCLConfig
    from slacbench.estimators.rbpf import PRESETS as RBPF_PRESETS
    from slacbench.estimators.rbpf import RBPFConfig

    assert apply_overrides(MCLConfig(), {"preset": "recovery"}) == MCL_PRESETS["recovery"]
    fast = apply_overrides(RBPFConfig(), {"particles": "70", "preset": " fast "})
    assert fast == dataclasses.replace(RBPF_PRESETS["fast"], particles=70)
    with pytest.raises(ConfigError, match="preset must be one of default, fast, not 'slow'"):
        apply_overrides(RBPFConfig(), {"preset": "slow"})


def test_a_plugin_style_plain_config_keeps_working_through_the_estimator_overrides():
    from slacbench.estimators.base import ConfigError, EstimatorConfig, apply_overrides

    @dataclass(frozen=True)
    class PluginConfig(EstimatorConfig):
        gain: float = 0.5
        window: int = 3
        smooth: bool = False
        name: str = "a"

    config = apply_overrides(PluginConfig(), {"gain": "2", "window": "5", "smooth": "on"})
    assert config == PluginConfig(gain=2.0, window=5, smooth=True)
    assert apply_overrides(PluginConfig(), {"name": " b "}).name == " b "
    with pytest.raises(ConfigError, match="setting 'window': cannot read '5.5' as int"):
        apply_overrides(PluginConfig(), {"window": "5.5"})
    with pytest.raises(ConfigError, match="unknown setting 'gian'; valid: gain, name, smooth, "
                                          "window$"):
        apply_overrides(PluginConfig(), {"gian": "1"})
    # no bounds were declared: any finite number is taken
    assert apply_overrides(PluginConfig(), {"gain": "-1e9"}).gain == -1e9


def test_a_plugin_config_with_its_own_post_init_keeps_its_checks():
    from slacbench.estimators.base import ConfigError, EstimatorConfig, apply_overrides

    @dataclass(frozen=True)
    class OldStyle(EstimatorConfig):
        blend: float = 0.2

        def __post_init__(self) -> None:
            if not 0.0 <= self.blend < 1.0:
                raise ValueError("blend must be in [0, 1)")

    assert apply_overrides(OldStyle(), {"blend": "0.5"}).blend == 0.5
    with pytest.raises(ConfigError, match=r"blend must be in \[0, 1\)"):
        apply_overrides(OldStyle(), {"blend": "2"})


def test_the_range_initializer_raises_its_own_error():
    from slacbench.estimators.range_init import RangeInitConfig, RangeInitError

    with pytest.raises(RangeInitError, match="^min_ranges must be >= 3, got 2$"):
        RangeInitConfig(min_ranges=2)
    with pytest.raises(RangeInitError, match="^growth must be > 1, got 1.0$"):
        RangeInitConfig(growth=1.0)


# -- the generated reference --------------------------------------------------------------------


def test_the_committed_settings_reference_is_what_the_generator_writes(tmp_path):
    from pathlib import Path

    from slacbench.eval import reference

    committed = Path(__file__).resolve().parents[2] / "docs" / "reference" / "settings.md"
    assert committed.read_text() == reference.render(), (
        f"docs/reference/settings.md is out of date; run `{reference.REGENERATE}`")
    out = tmp_path / "deep" / "settings.md"
    assert reference.main(["--out", str(out)]) == 0
    assert out.read_text() == committed.read_text()
    assert reference.main(["--out", str(out), "--check"]) == 0
    out.write_text("stale")
    assert reference.main(["--out", str(out), "--check"]) == 1


def test_the_reference_has_one_section_per_builtin_estimator_and_takes_more():
    from slacbench.estimators import registry
    from slacbench.eval import reference

    text = reference.render()
    builtins = [n for n in registry.available()
                if registry.load(n).__module__.startswith("slacbench.")]
    assert {"sir", "ekf", "rbpf", "mcl", "gtsam-batch", "gtsam-isam2", "dead-reckoning",
            "beacon-localization"} <= set(builtins)
    for name in builtins:
        assert f"\n## `{name}` (" in text
    assert "example-constant-velocity" not in text  # plugins document themselves
    assert "- `paper`: `particles_min=20000`, `particles_max=200000`" in text
    extra = reference.render([("Demo table", Demo)])
    assert "## Demo table" in extra and "| `count` | int |" in extra
    assert "## `sir`" not in extra


def test_registered_sections_follow_the_estimators(monkeypatch):
    from slacbench.eval import reference

    monkeypatch.setattr(reference, "SECTIONS", [])
    reference.register("Demo table", Demo)
    text = reference.render()
    assert text.index("## `sir`") < text.index("## Demo table")
    assert text.rstrip().endswith("| `scale` | float \\| None |  | `none` | > 0, finite, or none "
                                  "| a scale, or none |")


def test_the_committed_sweep_file_reference_is_what_the_generator_writes(tmp_path):
    from pathlib import Path

    from slacbench.eval import reference

    committed = Path(__file__).resolve().parents[2] / "docs" / "reference" / "sweep-file.md"
    assert committed.read_text() == reference.render_sweep_file(), (
        f"docs/reference/sweep-file.md is out of date; run "
        f"`{reference.regenerate('sweep-file.md')}`")
    out = tmp_path / "sweep-file.md"
    assert reference.main(["--page", "sweep-file.md", "--out", str(out)]) == 0
    assert out.read_text() == committed.read_text()
    assert reference.main(["--page", "sweep-file.md", "--out", str(out), "--check"]) == 0
    out.write_text("stale")
    assert reference.main(["--page", "sweep-file.md", "--out", str(out), "--check"]) == 1
    assert set(reference.PAGES) == {p.name for p in committed.parent.glob("*.md")}


def test_every_sweep_file_table_is_one_declaration_its_loader_reads():
    """Each table's keys, types and docs are its declaration's: an unknown key is refused
    listing exactly the declared fields, in order, and every field has a one-line doc."""
    from pathlib import Path

    from slacbench.eval import reference
    from slacbench.eval.plan import SweepError, parse_sweep
    from slacbench.eval.report import ReportError, report_settings

    tables = dict((cls.__name__, cls) for _, cls in reference.SWEEP_FILE_SECTIONS)
    assert set(tables) == {"SweepTable", "Study", "SourceTable", "QuickSettings", "ReportTable",
                           "Column", "Section"}
    for cls in tables.values():
        for spec in field_specs(cls):
            assert spec.setting.doc and "\n" not in spec.setting.doc, (cls.__name__, spec.name)
            assert spec.kind != "other" or spec.setting.type_text, (cls.__name__, spec.name)
    study = {"name": "a", "sources": ["tiny-2cam"], "estimators": ["dead-reckoning"]}
    column = {"metric": "robot_ate_m"}
    docs = {"SweepTable": {"study": [study]},
            "Study": {"study": [{**study, "bogus": 1}]},
            "SourceTable": {"study": [{**study, "sources": [{"source": "tiny-2cam",
                                                             "bogus": 1}]}]},
            "QuickSettings": {"study": [study], "quick": {"bogus": 1}},
            "ReportTable": {"study": [study], "report": {"bogus": 1}},
            "Column": {"study": [study], "report": {"columns": [{**column, "bogus": 1}]}},
            "Section": {"study": [study], "report": {"section": [{"study": "a", "bogus": 1}]}}}
    docs["SweepTable"]["bogus"] = 1
    for name, doc in docs.items():
        with pytest.raises((SweepError, ReportError)) as info:
            report_settings(parse_sweep(doc, Path(".")))
        valid = ", ".join(spec.name for spec in field_specs(tables[name]))
        assert str(info.value).endswith(f"bogus; valid: {valid}"), (name, str(info.value))


def test_a_section_registered_for_the_sweep_file_page_joins_it(monkeypatch):
    from slacbench.eval import reference

    monkeypatch.setattr(reference, "SWEEP_FILE_SECTIONS", list(reference.SWEEP_FILE_SECTIONS))
    reference.register("Demo table", Demo, page="sweep-file.md")
    assert reference.render_sweep_file().index("## `[[study]]`") < \
        reference.render_sweep_file().index("## Demo table")
    assert "## Demo table" not in reference.render()


def test_an_integer_past_floats_range_is_refused_for_any_config() -> None:
    """Handled once in the framework (it was the scenario sections' own case)."""
    from slacbench.datasets.laser import LaserConfig, LaserConfigError
    from slacbench.estimators.base import ConfigError
    from slacbench.estimators.sir import SIRConfig

    with pytest.raises(ConfigError, match=r"^walk_xy is too large: 1000"):
        SIRConfig(walk_xy=10**400)
    with pytest.raises(LaserConfigError, match=r"^\[laser\] sigma is too large: 1000"):
        LaserConfig(sigma=10**400)
    from slacbench.datasets.scenario import RobotConfig, ScenarioError

    with pytest.raises(ScenarioError, match=r"^\[robot\] speed is too large: 1000"):
        RobotConfig(speed=10**400)
