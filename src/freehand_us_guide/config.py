"""Building the core's config dataclasses from plain mappings (YAML files, ROS parameters).

Every value is checked against its field's annotation, so a wrong type or shape is one line
``parameter 'section/key' = <value>: <what is allowed>`` (a ValueError; the nodes log it and
exit 2) instead of a traceback later, and an unknown key is refused rather than ignored:

- ``float``: a number (an int becomes a float); ``int``: a whole number; never a bool.
  Text in exponent form (``1e-3``, ``5.0e6``) counts as a number: YAML 1.1 and roslaunch
  read those as strings. Any other text is refused.
- ``bool``: true or false only (not 0/1, not a string).
- ``str``: text only. A number is refused, not converted: roslaunch turns ``results_dir:=20240115``
  into an int, and converting back can change the text (``0123`` → 123, ``1_0`` → 10); the message
  says to quote it (YAML) or use ``type="str"`` (a launch file's ``<param>``).
- ``tuple[X, Y, Z]``: a list of exactly that many values of those types; ``tuple[X, ...]``: a list
  of any length. Bare ``tuple``: a list of numbers, or of lists of numbers (coordinates, boxes),
  kept as given; its length is the dataclass's ``validate()``'s to check.
- ``dict``: a mapping whose content the caller checks (a phantom's materials).
- a dataclass: a nested section, built recursively. A section that is present but empty
  (``roi: {}``, or ``roi:`` with every key commented out) is refused: it is almost always a
  mistake, and leaving the section out gives the defaults.

Fields without a default must be given. ``section`` "~" (a node's private namespace) or "" is
the root: parameters are named without it, as the configs' own ``validate()`` name them.
"""
from __future__ import annotations

import dataclasses
import re
import typing
from typing import Any, Mapping, TypeVar

import yaml

T = TypeVar("T")

# Exponent forms YAML 1.1 (no dot or no sign: 1e-3, 5.0e6) and roslaunch (no dot) read as text.
_EXPONENT_NUMBER = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)[eE][-+]?\d+")
_PLURAL = {float: "numbers", int: "whole numbers", bool: "true/false values", str: "texts", dict: "sections"}


class _Refused(Exception):
    """A scalar that does not fit its annotation; the caller names the parameter."""


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None, section: str, **fixed: Any) -> T:
    """An instance of dataclass ``cls`` with the fields given in ``mapping``; defaults for the rest.

    ``mapping`` None is an absent section (all defaults). ``fixed`` sets fields that are not
    read from the mapping (a material's name is its key); the mapping may not contain them.
    The result's ``validate()`` runs when it has one.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise _error(section or "(top level)", mapping, _describe(cls))
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name not in fixed}
    unknown = sorted((key for key in mapping if key not in fields), key=str)
    if unknown:
        given = ", ".join(f"'{_join(section, key)}' = {mapping[key]!r}" for key in unknown)
        raise ValueError(f"parameter{'s' if len(unknown) > 1 else ''} {given}: unknown; "
                         f"known: {', '.join(sorted(fields))}")
    values = {}
    for name, field in fields.items():
        key = _join(section, name)
        if name in mapping:
            values[name] = _value(hints[name], mapping[name], key)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ValueError(f"parameter '{key}' is missing: {_describe(hints[name])}")
    instance = cls(**values, **fixed)
    if hasattr(instance, "validate"):
        instance.validate()
    return instance


def _join(section: str, key: str) -> str:
    return str(key) if section in ("", "~") else f"{section}/{key}"


def _error(name: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"parameter '{name}' = {value!r}: {allowed}")


def _value(hint: Any, value: Any, name: str) -> Any:
    """``value`` checked (and converted) for a field annotated ``hint``."""
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise _error(name, value, _describe(hint))
        if not value:
            raise _error(name, value, "an empty section: give its keys, or leave it out for the defaults")
        return from_mapping(hint, value, name)
    if hint is dict:
        if not isinstance(value, Mapping):
            raise _error(name, value, _describe(hint))
        return dict(value)
    if hint is tuple or typing.get_origin(hint) is tuple:
        return _tuple(hint, value, name)
    try:
        return _scalar(hint, value)
    except _Refused:
        raise _error(name, value, _describe(hint)) from None


def _tuple(hint: Any, value: Any, name: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise _error(name, value, _describe(hint))
    args = typing.get_args(hint)
    if not args:
        items = [None] * len(value)              # bare tuple: numbers or lists of numbers
    elif len(args) == 2 and args[1] is Ellipsis:
        items = [args[0]] * len(value)
    elif len(args) == len(value):
        items = list(args)
    else:
        raise _error(name, value, _describe(hint))
    if any(item is dict or dataclasses.is_dataclass(item) for item in items):
        return tuple(_value(item, v, f"{name}/{i}") for i, (item, v) in enumerate(zip(items, value)))
    try:
        return tuple(_bare_item(v) if item is None else _scalar(item, v) for item, v in zip(items, value))
    except _Refused:
        raise _error(name, value, _describe(hint)) from None


def _bare_item(value: Any) -> Any:
    """An element of a bare ``tuple`` field: a number as given, or a list of numbers as a tuple."""
    if isinstance(value, (list, tuple)):
        return tuple(_bare_number(v) for v in value)
    return _bare_number(value)


def _bare_number(value: Any) -> int | float:
    return _number(int if isinstance(value, int) else float, value)


def _scalar(hint: Any, value: Any) -> Any:
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise _Refused
    if hint in (int, float):
        return _number(hint, value)
    if hint is str:
        if isinstance(value, str):
            return value
        raise _Refused
    raise TypeError(f"from_mapping cannot check fields annotated {hint!r}")


def _number(kind: type, value: Any) -> int | float:
    if isinstance(value, str) and _EXPONENT_NUMBER.fullmatch(value):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Refused
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise _Refused
        return int(value)
    return float(value)


def _describe(hint: Any) -> str:
    """What a field annotated ``hint`` accepts, for the error message."""
    if dataclasses.is_dataclass(hint):
        return f"a section with keys {', '.join(sorted(f.name for f in dataclasses.fields(hint) if f.init))}"
    if hint is dict:
        return "a section of keys"
    if hint is tuple:
        return "a list of numbers (or of lists of numbers)"
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_PLURAL[args[0]]}"
        if len(set(args)) == 1:
            return f"a list of {len(args)} {_PLURAL[args[0]]}"
        return f"a list [{', '.join(_describe(a) for a in args)}]"
    return {float: "a number", int: "a whole number", bool: "true or false",
            str: "a text (quote it in YAML; type=\"str\" on a launch file's <param>)"}[hint]


def load_yaml(path: str) -> dict:
    with open(path, encoding="utf-8") as stream:
        return yaml.safe_load(stream) or {}
