"""Config fields declared once: type, unit, default, bounds or choices, and a one-line doc.

Every field of a frozen config dataclass is declared with :func:`setting`; its type comes from
the annotation. From that one declaration this module derives the validation
(:func:`validate`), the reading of a text value such as ``--set key=value``
(:func:`parse`, :func:`replace_from_text`) and the reference table (:func:`reference_table`).
Rules that tie two fields together (``particles_min <= particles_max``) are the only checks
written by hand, in the class's :meth:`Settings._check`.

Usage::

    from dataclasses import dataclass
    from slacbench.core.errors import InputError
    from slacbench.core.settings import Settings, setting

    class LaserError(InputError): ...

    @dataclass(frozen=True)
    class LaserConfig(Settings):
        settings_error = LaserError          # optional; SettingError by default
        n_beams: int = setting(360, low=2, doc="beams per scan")
        max_range: float = setting(8.0, unit="m", low=0, low_open=True, doc="farthest reading")
        gate: float = setting(0.0, low=0, allow_inf=True, doc="chi-square gate (0: none)")
        mode: str = setting("fast", choices=("fast", "exact"), doc="ray casting")
        offsets: tuple[float, ...] = setting((), unit="s", doc="per-beam delays")
        seed: int | None = setting(None, low=0, doc="a fixed seed, or none")

        def _check(self) -> None:            # cross-field rules only
            if self.n_beams > 10_000 and self.mode == "exact":
                raise LaserError("mode=exact needs n_beams <= 10000")

    LaserConfig(n_beams=1)          # LaserError: n_beams must be >= 2, got 1
    parse(LaserConfig, "max_range", "abc")   # ... setting 'max_range': cannot read 'abc' as float
    replace_from_text(LaserConfig(), {"n_beams": "720", "offsets": "0.1,0.2"})
    print(reference_table(LaserConfig))      # Markdown: name, type, unit, default, allowed, doc

A class that needs a ``__post_init__`` of its own (to normalize a value before it is checked)
calls ``super().__post_init__()`` from it.

Declarations (:func:`setting`): ``low`` / ``high`` are inclusive bounds unless ``low_open`` /
``high_open``; ``choices`` lists the allowed values; float fields refuse NaN always and
+-inf unless ``allow_inf``; bounds and finiteness of a ``tuple[...]`` field apply to each
element; an optional field (``X | None``) also takes None. ``unit`` is a short symbol (m, rad,
deg, px, s, 1) and ``doc`` one line.

Supported annotations: ``bool``, ``int``, ``float``, ``str``, ``tuple[T, ...]`` of those, and
``T | None`` of any of them. Validation normalizes what it accepts: an integral float to an
int field becomes an int (2000.0 -> 2000), an int to a float field a float, numpy scalars
Python ones, a list to a tuple field a tuple. A field with another annotation (a nested
config, a tuple of pairs) is left to the class's own checks (its bounds and choices are not
applied), and a text value for it is read as none, an int, a float or else the text.

A field whose value is given in another form (a count or a list, a nested table) declares
``convert``, the function from that form to the field's value, and ``type_text``, the type as
the reference shows it (``"int or list of int"``); :func:`slacbench.core.config.read_table`
and :func:`~slacbench.core.config.build_section` apply the converter to a value the table gives
(never to the default, which is already the field's value), and validation then checks the
result as the annotation says.

A plain dataclass field (no :func:`setting`) is a declaration with no unit, bounds or doc:
its annotation alone types it, so a plugin's config written without this module validates
and parses as before.

Text (:func:`parse`): bool ``true/false/yes/no/on/off/1/0``; int and float as Python reads
them (``inf`` and ``nan`` read as floats and are then refused unless declared); str as given,
or one of ``choices``; a tuple as comma-separated values (``0,5,9``, optionally in ``()`` or
``[]``; empty for ``()``); ``none`` for None in an optional field.

Errors are :class:`~slacbench.core.errors.InputError` subclasses (the class's
``settings_error``, else :class:`SettingError`) with one line naming the field: ``particles_min
must be >= 2, got 0``, ``resampler must be one of systematic, multinomial, got 'bogus'``,
``setting 'particles_min': cannot read 'abc' as int``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from slacbench.core.errors import InputError

__all__ = [
    "METADATA_KEY", "FieldSpec", "Setting", "SettingError", "Settings", "field_specs",
    "parse", "reference_table", "replace_from_text", "setting", "validate",
]

#: The key of a field's ``dataclasses.field(metadata=...)`` that holds its :class:`Setting`.
METADATA_KEY = "slacbench.setting"

#: Element kinds a field can have (besides "other", which is not checked).
_SCALARS: dict[type, str] = {bool: "bool", int: "int", float: "float", str: "str"}
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")

T = TypeVar("T")


class SettingError(InputError):
    """A config value breaks its declaration, or a text value does not read as its type."""


@dataclass(frozen=True)
class Setting:
    """What :func:`setting` declares about one field beyond its annotation and default.

    unit: short symbol (``m``, ``rad``, ``deg``, ``px``, ``s``, ``1``; empty when none).
    low, high: bounds, inclusive unless low_open / high_open. choices: the allowed values.
    allow_inf: a float field may be +-inf (NaN is always refused). doc: one line.
    convert: turns a value given in another form into the field's (None: given as it is).
    type_text: the type as the reference shows it (empty: from the annotation).
    """

    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[Any, ...] | None = None
    allow_inf: bool = False
    doc: str = ""
    convert: Callable[[Any], Any] | None = None
    type_text: str = ""

    def requirement(self) -> str:
        """The bound or choice in words (``>= 2``, ``in (0, 1]``, ``one of a, b``; empty if none)."""
        if self.choices is not None:
            return "one of " + ", ".join(_show_choice(c) for c in self.choices)
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            return (f"in {'(' if self.low_open else '['}{_num(lo)}, "
                    f"{_num(hi)}{')' if self.high_open else ']'}")
        if lo is not None:
            return f"{'>' if self.low_open else '>='} {_num(lo)}"
        if hi is not None:
            return f"{'<' if self.high_open else '<='} {_num(hi)}"
        return ""

    def admits(self, value: Any) -> bool:
        """Whether a (scalar, already typed) value meets the bounds and choices."""
        if self.choices is not None:
            return value in self.choices
        if self.low is not None and not (value > self.low if self.low_open else value >= self.low):
            return False
        return self.high is None or bool(value < self.high if self.high_open
                                         else value <= self.high)


def setting(default: Any = dataclasses.MISSING, *, unit: str = "", low: float | None = None,
            high: float | None = None, low_open: bool = False, high_open: bool = False,
            choices: Iterable[Any] | None = None, allow_inf: bool = False,
            doc: str = "", convert: Callable[[Any], Any] | None = None,
            type_text: str = "") -> Any:
    """A dataclass field declared with its unit, bounds or choices and a one-line doc.

    Returns ``dataclasses.field(default=default, metadata={METADATA_KEY: Setting(...)})``; the
    field's type is its annotation. See the module docstring for the meaning of each argument.
    """
    if choices is not None and (low is not None or high is not None):
        raise TypeError("a setting has either bounds or choices, not both")
    if "\n" in doc:
        raise TypeError("a setting's doc is one line")
    declared = Setting(unit=unit, low=low, high=high, low_open=low_open, high_open=high_open,
                       choices=None if choices is None else tuple(choices),
                       allow_inf=allow_inf, doc=doc, convert=convert, type_text=type_text)
    return dataclasses.field(default=default, metadata={METADATA_KEY: declared})


@dataclass(frozen=True)
class FieldSpec:
    """One field as the annotation and the declaration give it.

    kind: ``bool``, ``int``, ``float``, ``str`` or ``other`` (of the element, for a tuple);
    sequence: a ``tuple[kind, ...]``; optional: None allowed; default: the field's default
    (``dataclasses.MISSING`` when it has none); setting: the declaration (an empty one for a
    plain field).
    """

    name: str
    kind: str
    sequence: bool
    optional: bool
    default: Any
    setting: Setting

    @property
    def type_name(self) -> str:
        """The type as written (``int``, ``tuple[float, ...]``, ``str | None``), or the
        declared ``type_text``."""
        if self.setting.type_text:
            return self.setting.type_text
        name = f"tuple[{self.kind}, ...]" if self.sequence else self.kind
        return f"{name} | None" if self.optional else name

    @property
    def text_form(self) -> str:
        """What a text value must read as, for the error message."""
        return f"a comma-separated list of {self.kind}" if self.sequence else self.kind


class Settings:
    """Base of a config dataclass whose fields are declared with :func:`setting`.

    ``__post_init__`` validates every field from its declaration (:func:`validate`), then calls
    :meth:`_check` for the rules between fields. A subclass sets ``settings_error`` to raise its
    own :class:`~slacbench.core.errors.InputError` subclass, and ``toml_table`` to name the TOML
    table in messages (``[laser] max_range must be > 0 (m), got -8.0``).
    """

    settings_error: ClassVar[type[InputError]] = SettingError
    #: The TOML table these settings come from, for messages; empty: no prefix.
    toml_table: ClassVar[str] = ""

    def __post_init__(self) -> None:
        error = _error_class(self, None)
        try:
            validate(self, error)
        except error as exc:
            where = f"[{self.toml_table}] " if self.toml_table else ""
            raise error(f"{where}{self._reworded(str(exc))}") from None
        self._check()

    def _check(self) -> None:
        """Rules between fields (raise ``settings_error``); none by default."""

    def _reworded(self, message: str) -> str:
        """A field's error message as this class says it (as it is by default)."""
        return message


# ----------------------------------------------------------------------------------------------
# Reading the declarations
# ----------------------------------------------------------------------------------------------


#: field_specs per class (a class's fields do not change once it is defined).
_SPECS: dict[type, tuple[FieldSpec, ...]] = {}


def field_specs(cls: type) -> tuple[FieldSpec, ...]:
    """The :class:`FieldSpec` of every ``__init__`` field of the dataclass ``cls``, in order."""
    if cls not in _SPECS:
        _SPECS[cls] = _read_specs(cls)
    return _SPECS[cls]


def _read_specs(cls: type) -> tuple[FieldSpec, ...]:
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):  # an annotation that names what its module cannot see
        hints = {}
    specs = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        kind, sequence, optional = _kind_of(hints.get(f.name, Any))
        default = f.default
        if default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        declared = f.metadata.get(METADATA_KEY, Setting())
        if kind in ("bool", "str") and (declared.low is not None or declared.high is not None):
            raise TypeError(f"{cls.__name__}.{f.name}: a {kind} setting has no bounds")
        specs.append(FieldSpec(f.name, kind, sequence, optional, default, declared))
    return tuple(specs)


def _kind_of(hint: Any) -> tuple[str, bool, bool]:
    """(element kind, is a tuple[..., ...], None allowed) of an annotation."""
    optional = False
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        if len(args) != 1:
            return "other", False, optional
        hint = args[0]
        origin = typing.get_origin(hint)
    if hint in _SCALARS:
        return _SCALARS[hint], False, optional
    if origin is tuple:
        items = typing.get_args(hint)
        if len(items) == 2 and items[1] is Ellipsis and items[0] in _SCALARS:
            return _SCALARS[items[0]], True, optional
    return "other", False, optional


def _spec(cls: type, name: str) -> FieldSpec:
    for spec in field_specs(cls):
        if spec.name == name:
            return spec
    raise KeyError(name)


def _error_class(obj: Any, error: type[Exception] | None) -> type[Exception]:
    if error is not None:
        return error
    cls = obj if isinstance(obj, type) else type(obj)
    return getattr(cls, "settings_error", SettingError)


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------


def validate(config: Any, error: type[Exception] | None = None) -> None:
    """Check every field of the dataclass instance ``config`` against its declaration, and
    store each accepted value in its normal form (see the module docstring).

    Raises ``error`` (by default the class's ``settings_error``, else :class:`SettingError`)
    with one line naming the first field that breaks its declaration.
    """
    err = _error_class(config, error)
    for spec in field_specs(type(config)):
        value = getattr(config, spec.name)
        checked = _checked(spec, value, err)
        if checked is not value:
            object.__setattr__(config, spec.name, checked)  # frozen: normalized in place


def _checked(spec: FieldSpec, value: Any, err: type[Exception]) -> Any:
    if value is None and spec.optional:
        return None
    if spec.kind == "other":
        return value
    if not spec.sequence:
        return _checked_scalar(spec, spec.name, value, err)
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise err(f"{spec.name} must be a tuple of {spec.kind}, got {value!r}")
    items = tuple(value)
    try:
        out = tuple(_checked_scalar(spec, f"{spec.name} entries", v, err, type_error=True)
                    for v in items)
    except _TypeMismatch:
        raise err(f"{spec.name} must be a tuple of {spec.kind}, got {items!r}") from None
    return out


class _TypeMismatch(Exception):
    """A tuple's element is not of the element kind (reported for the whole tuple)."""


def _checked_scalar(spec: FieldSpec, label: str, value: Any, err: type[Exception],
                    type_error: bool = False) -> Any:
    try:
        typed = _typed(spec.kind, value)
    except OverflowError:  # an integer past float's range, given to a float field
        raise err(f"{label} is too large: {value}") from None
    if typed is None:
        if type_error:
            raise _TypeMismatch
        raise err(f"{label} must be {_KIND_WORDS[spec.kind]}, got {value!r}")
    declared = spec.setting
    need = declared.requirement()
    if spec.kind == "float" and (math.isnan(typed) or (math.isinf(typed)
                                                       and not declared.allow_inf)):
        raise err(f"{label} must be finite{' and ' + need if need else ''}, got {typed!r}")
    if not declared.admits(typed):
        raise err(f"{label} must be {need}, got {_show(typed)}")
    return typed


_KIND_WORDS = {"bool": "true or false", "int": "an integer", "float": "a number",
               "str": "a string"}


def _typed(kind: str, value: Any) -> Any:
    """``value`` as the Python scalar of ``kind``, or None when it is not one."""
    if kind == "bool":
        return bool(value) if isinstance(value, (bool, np.bool_)) else None
    if isinstance(value, (bool, np.bool_)):
        return None  # True is no number here, whatever Python says
    if kind == "int":
        if isinstance(value, numbers.Integral):
            return int(value)
        if isinstance(value, numbers.Real) and math.isfinite(value) and float(value).is_integer():
            return int(float(value))
        return None
    if kind == "float":
        return float(value) if isinstance(value, numbers.Real) else None
    return value if isinstance(value, str) else None


def _show(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def _num(bound: float) -> str:
    return str(int(bound)) if float(bound).is_integer() else repr(float(bound))


def _show_choice(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


# ----------------------------------------------------------------------------------------------
# Text values
# ----------------------------------------------------------------------------------------------


def parse(cls: type, name: str, text: object, error: type[Exception] | None = None) -> Any:
    """The value of field ``name`` of the dataclass ``cls`` that ``text`` gives.

    A value that is not a ``str`` (given from Python or a TOML file) is read as its text
    (``True`` as ``true``, a tuple as its comma-separated entries), so it converts and is
    checked exactly as the command line's would. Raises ``error`` (by default the class's
    ``settings_error``) ``setting 'name': cannot read 'text' as <type>``; bounds are checked
    when the config is built (:func:`validate`).
    """
    spec = _spec(cls, name)
    raw = _as_text(text)
    err = _error_class(cls, error)
    if spec.optional and raw.strip().lower() == "none":
        return None
    try:
        if spec.sequence:
            return tuple(_read(spec.kind, p) for p in _split(raw))
        value = _read(spec.kind, raw)
    except ValueError:
        raise err(f"setting {name!r}: cannot read {raw!r} as {spec.text_form}") from None
    choices = spec.setting.choices
    if choices is not None and spec.kind == "str":
        value = value.strip()
        if value not in choices:
            raise err(f"setting {name!r}: cannot read {raw!r} as one of "
                      f"{', '.join(map(_show_choice, choices))}") from None
    return value


def _as_text(value: object) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


def _split(raw: str) -> list[str]:
    body = raw.strip()
    if len(body) >= 2 and (body[0], body[-1]) in (("(", ")"), ("[", "]")):
        body = body[1:-1]
    return [p for p in body.split(",") if p.strip()]


def _read(kind: str, raw: str) -> Any:
    if kind == "bool":
        low = raw.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(raw)
    if kind == "int":
        return int(raw)
    if kind == "float":
        return float(raw)
    if kind == "str":
        return raw
    # An annotation this module does not type: the old guess, a number where one reads.
    for reader in (int, float):
        try:
            return reader(raw)
        except ValueError:
            pass
    return raw


def replace_from_text(config: T, values: Mapping[str, object],
                      error: type[Exception] | None = None,
                      extra_keys: Iterable[str] = ()) -> T:
    """A copy of the dataclass instance ``config`` with each ``values`` entry read by
    :func:`parse` and the result validated (the class's ``__post_init__``).

    An unknown key raises ``error`` ``unknown setting 'key'; valid: a, b, ...`` (the field
    names plus ``extra_keys``, keys the caller handles itself); a ``TypeError`` or
    ``ValueError`` of building the config is re-raised as ``error`` with its message.
    """
    cls = type(config)
    err = _error_class(cls, error)
    names = [s.name for s in field_specs(cls)]
    parsed: dict[str, Any] = {}
    for key, raw in values.items():
        if key not in names:
            valid = sorted({*names, *extra_keys})
            raise err(f"unknown setting {key!r}; valid: {', '.join(valid)}")
        parsed[key] = parse(cls, key, raw, err)
    if not parsed:
        return config
    try:
        return dataclasses.replace(config, **parsed)  # type: ignore[type-var]
    except err:
        raise
    except (TypeError, ValueError) as exc:
        raise err(str(exc)) from None


# ----------------------------------------------------------------------------------------------
# Reference docs
# ----------------------------------------------------------------------------------------------


def reference_table(cls: type) -> str:
    """A Markdown table of the fields of ``cls``: name, type, unit, default, allowed values
    (bounds, choices, finiteness) and doc, one row a field."""
    rows = ["| setting | type | unit | default | allowed | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    for spec in field_specs(cls):
        cells = [f"`{spec.name}`", spec.type_name, spec.setting.unit, _default_text(spec),
                 _allowed_text(spec), spec.setting.doc]
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(rows) + "\n"


def _default_text(spec: FieldSpec) -> str:
    d = spec.default
    if d is dataclasses.MISSING:
        return "(required)"
    if d is None:
        return "`none`"
    if spec.sequence or isinstance(d, tuple):
        return f"`{','.join(map(_show_choice, d))}`" if d else "`()`"
    if isinstance(d, str):
        return f"`{d}`" if d else '`""`'
    return f"`{_show_choice(d)}`"


def _allowed_text(spec: FieldSpec) -> str:
    parts = []
    need = spec.setting.requirement()
    if need:
        parts.append(f"each {need}" if spec.sequence else need)
    if spec.kind == "float":
        parts.append("inf allowed" if spec.setting.allow_inf else "finite")
    if spec.optional:
        parts.append("or none")
    return ", ".join(parts)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")
