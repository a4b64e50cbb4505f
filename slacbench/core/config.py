"""Building frozen config dataclasses from TOML tables, with one-line errors.

Every configurable part (scenario sections, laser, map, rendering, detection) turns its TOML
table into its frozen dataclass through :func:`build_section`. A dataclass whose fields are
declared with :func:`slacbench.core.settings.setting` (a :class:`~slacbench.core.settings.Settings`
subclass) validates each TOML value against its declaration when it is built; one with no
error class of its own has those errors raised as the section's.
"""

from __future__ import annotations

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
    tables, arrays of pairs). A table that is not a mapping, an unknown key, a value its
    converter rejects or a missing/ill-typed argument raises ``error`` with a one-line message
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
    for key, to_field in (convert or {}).items():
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
