"""Config tables: frozen dataclasses built from a mapping (TOML, ``--set``), checked field by field.

One mechanism for every table of a config file: the task (:mod:`mamtp_mj.task`) and the training
hyperparameters (``mamtp.training.config``). A table is a frozen dataclass with a :class:`Table`
beside it; its ``__post_init__`` calls :meth:`Table.check_types` (type checks and the few
lossless conversions below), then its own value checks through :meth:`Table.fail` /
:meth:`Table.check`. :meth:`Table.from_dict` builds it from a mapping, refusing unknown keys.

Every error is one line naming the field, the value and what is allowed::

    task field relative_speed=5 is not allowed: must be in (0, 3]

Field types, from the dataclass annotations:

- ``int``: a bool is not an int;
- ``float``: an int is accepted and converted (TOML's ``relative_speed = 1``); NaN and infinity
  are refused;
- ``bool``, ``str``;
- a :class:`~enum.StrEnum` subclass: a closed set of strings, given as plain strings (TOML) or
  members, stored as the member; :meth:`Table.to_dict` writes the plain string back, so a file
  or a checkpoint written from a table holds only plain values;
- ``tuple[X, ...]`` of one of the above: a list or a tuple, stored as a tuple;
- ``X | None``: None passes (a table resolves such a default before its value checks).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Generic, NoReturn, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A bad config value or key; the message is one line."""


def is_int(value: Any) -> bool:
    """An int that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or a float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class _Kind:
    """What one field holds: ``base`` (int, float, bool, str or a StrEnum), ``item`` for a tuple."""

    base: type
    optional: bool = False
    item: _Kind | None = None


def _kind_of(hint: Any) -> _Kind:
    optional = False
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"config field type {hint!r}: only X | None unions are supported")
        hint, optional = args[0], True
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) != 2 or args[1] is not Ellipsis:
            raise TypeError(f"config field type {hint!r}: only tuple[X, ...] is supported")
        return _Kind(tuple, optional, _kind_of(args[0]))
    if hint in (int, float, bool, str) or (isinstance(hint, type) and issubclass(hint, enum.StrEnum)):
        return _Kind(hint, optional)
    raise TypeError(f"config field type {hint!r} is not supported")


_TYPE_WORDS = {int: "integers", float: "numbers", bool: "true or false values", str: "strings"}


class Table(Generic[T]):
    """The checks of one frozen dataclass ``cls``, the table ``name`` of a config file ("task",
    "train"); errors are ``error`` (a :class:`ConfigError` subclass)."""

    def __init__(self, cls: type[T], name: str, error: type[ConfigError] = ConfigError) -> None:
        self.cls, self.name, self.error = cls, name, error
        self.field_names: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(cls))
        self.defaults: dict[str, Any] = {
            f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING
        }
        self._kinds: dict[str, _Kind] | None = None  # resolved on first use (annotations are strings)

    @property
    def kinds(self) -> dict[str, _Kind]:
        if self._kinds is None:
            hints = typing.get_type_hints(self.cls)
            self._kinds = {name: _kind_of(hints[name]) for name in self.field_names}
        return self._kinds

    # ---- errors ----
    def fail(self, name: str, value: Any, allowed: str) -> NoReturn:
        """Raise the one-line error ``<table> field NAME=VALUE is not allowed: ALLOWED``."""
        raise self.error(f"{self.name} field {name}={value!r} is not allowed: {allowed}")

    def check(self, obj: T, names: str | Iterable[str], test: Callable[[Any], bool], allowed: str) -> None:
        """The field-level check: :meth:`fail` on the first of ``names`` whose value fails ``test``."""
        for name in (names,) if isinstance(names, str) else names:
            value = getattr(obj, name)
            if not test(value):
                self.fail(name, value, allowed)

    # ---- types ----
    def _coerce(self, name: str, kind: _Kind, value: Any) -> Any:
        if value is None and kind.optional:
            return None
        base = kind.base
        if base is bool:
            if not isinstance(value, bool):
                self.fail(name, value, "must be true or false")
        elif base is int:
            if not is_int(value):
                self.fail(name, value, "must be an integer")
        elif base is float:
            if not is_number(value):
                self.fail(name, value, "must be a number")
            try:
                as_float = float(value)
            except OverflowError:  # an int beyond the float range
                as_float = math.inf
            if not math.isfinite(as_float):
                self.fail(name, value, "must be finite (no NaN or infinity)")
            if is_int(value):
                value = as_float
        elif base is str:
            if not isinstance(value, str):
                self.fail(name, value, "must be a string")
        elif base is tuple:
            assert kind.item is not None
            if not isinstance(value, (list, tuple)):
                self.fail(name, value, f"must be a list of {_TYPE_WORDS.get(kind.item.base, 'values')}")
            items = []
            for item in value:
                try:
                    items.append(self._coerce(name, kind.item, item))
                except self.error:
                    self.fail(name, value, f"must be a list of {_TYPE_WORDS.get(kind.item.base, 'values')}")
            value = tuple(items)
        else:  # a StrEnum: a closed set of strings
            members = {m.value: m for m in base}
            if not isinstance(value, str) or value not in members:
                self.fail(name, value, f"one of {list(members)}")
            value = members[value]
        return value

    def check_types(self, obj: T) -> None:
        """Check every field's type in place (call it from ``__post_init__`` first): ints become
        floats in float fields, lists tuples, strings enum members; one-line error otherwise."""
        for name, kind in self.kinds.items():
            value = getattr(obj, name)
            clean = self._coerce(name, kind, value)
            if clean is not value:
                object.__setattr__(obj, name, clean)

    # ---- mappings ----
    def unknown_key_error(self, key: str, source: str) -> ConfigError:
        """The one-line error of an unknown key (also for ``--set``)."""
        return self.error(f"{source}: unknown {self.name} key {key!r}; known keys: "
                          f"{', '.join(self.field_names)}")

    def from_dict(self, data: Mapping[str, Any], source: str | None = None) -> T:
        """Build the table from a mapping (a TOML table), refusing unknown keys (one-line error;
        ``source`` names the file, the table's name when None)."""
        unknown = sorted(set(data) - set(self.field_names))
        if unknown:
            raise self.unknown_key_error(unknown[0], self.name if source is None else source)
        return self.cls(**data)

    def to_dict(self, obj: T) -> dict[str, Any]:
        """Plain dict of every field (TOML-, JSON- and ``torch.load(weights_only=True)``-able):
        enum members become their strings, tuples lists."""
        return {name: _plain(getattr(obj, name)) for name in self.field_names}


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value
