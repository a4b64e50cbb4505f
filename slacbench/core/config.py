"""Building frozen config dataclasses from TOML tables, with one-line errors.

Every configurable part (scenario sections, laser, map, rendering, detection) turns its TOML
table into its frozen dataclass through :func:`build_section`. A dataclass whose fields are
declared with :func:`slacbench.core.settings.setting` (a :class:`~slacbench.core.settings.Settings`
subclass) validates each TOML value against its declaration when it is built; one with no
error class of its own has those errors raised as the section's. The sweep file's tables are
read by :func:`read_table`, whose errors name the table in the caller's words and list the
valid keys.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

from slacbench.core.errors import InputError
from slacbench.core.settings import SettingError, field_specs

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

#: A frozen config dataclass built from a TOML table.
Config = TypeVar("Config", bound="DataclassInstance")


def build_section(cls: type[Config], table: Any, where: str,
                  error: type[Exception] = InputError,
                  convert: Mapping[str, Callable[[Any], Any]] | None = None) -> Config:
    """The frozen config ``cls(**table)`` of the TOML table ``[where]``.

    convert maps a key to the function that turns its TOML value into the field's type (nested
    tables, arrays of pairs), beside the converters the fields declare (``setting(convert=)``).
    A table that is not a mapping, an unknown key, a value its converter rejects or a
    missing/ill-typed argument raises ``error`` with a one-line message
    naming the section; the config's ``__post_init__`` validates the values (a
    :class:`~slacbench.core.settings.SettingError` of a class without its own error class
    becomes ``error``, prefixed with the section).
    """
    if not isinstance(table, dict):
        raise error(f"[{where}] must be a table")
    unknown = set(table) - {spec.name for spec in field_specs(cls)}
    if unknown:
        # a quoted TOML key may hold a line break: such keys are shown escaped, on one line
        names = sorted(k if k.isprintable() else repr(k) for k in unknown)
        raise error(f"unknown key(s) in [{where}]: {', '.join(names)}")
    kw = dict(table)
    declared = {spec.name: spec.setting.convert for spec in field_specs(cls)
                if spec.setting.convert is not None}
    for key, to_field in {**declared, **(convert or {})}.items():
        if key in kw:
            try:
                kw[key] = to_field(kw[key])
            except error:
                raise  # a nested table's own message already names it
            except (TypeError, ValueError, IndexError) as exc:
                raise error(f"[{where}] {key}: {exc}") from None
    try:
        return cls(**kw)
    except TypeError as exc:
        raise error(f"[{where}]: {exc}") from None
    except SettingError as exc:
        if isinstance(exc, error):
            raise
        raise error(f"[{where}] {exc}") from None


def read_table(cls: type[Config], table: Any, where: str,
               error: type[Exception] = InputError) -> Config:
    """The frozen config ``cls`` of the TOML table ``where`` (free text naming it, such as
    ``[quick]`` or ``[[study]] 'a'``), every key read through its field's declaration.

    Refused with ``error``, in one line: a table that is not a mapping, an unknown key
    (``unknown key(s) in <where>: k; valid: <the fields, in declaration order>``), a missing
    key of a field without a default (``<where>: k is required (<its doc>)``). Each given value
    goes through its field's declared converter (``setting(convert=)``), then the config's
    ``__post_init__`` checks it; an :class:`~slacbench.core.errors.InputError` of either (a
    nested table's included) is ``error`` prefixed ``<where>: ``, a ``TypeError`` or
    ``ValueError`` of a converter ``<where>: k: ...``.
    """
    if not isinstance(table, dict):
        raise error(f"{where} must be a table")
    specs = field_specs(cls)
    names = [spec.name for spec in specs]
    unknown = set(table) - set(names)
    if unknown:
        # a quoted TOML key may hold a line break: such keys are shown escaped, on one line
        shown = sorted(k if k.isprintable() else repr(k) for k in unknown)
        raise error(f"unknown key(s) in {where}: {', '.join(shown)}; valid: {', '.join(names)}")
    kw: dict[str, Any] = {}
    for spec in specs:
        if spec.name not in table:
            if spec.default is dataclasses.MISSING:
                doc = f" ({spec.setting.doc})" if spec.setting.doc else ""
                raise error(f"{where}: {spec.name} is required{doc}")
            continue
        value = table[spec.name]
        if spec.setting.convert is not None:
            try:
                value = spec.setting.convert(value)
            except InputError as exc:
                raise error(f"{where}: {exc}") from None
            except (TypeError, ValueError) as exc:
                raise error(f"{where}: {spec.name}: {exc}") from None
        kw[spec.name] = value
    try:
        return cls(**kw)
    except InputError as exc:
        raise error(f"{where}: {exc}") from None
