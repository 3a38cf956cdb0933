"""Building the core's config dataclasses from plain mappings (YAML files, ROS parameters)."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping, TypeVar

import yaml

T = TypeVar("T")


def from_mapping(cls: type[T], mapping: Mapping[str, Any] | None, section: str) -> T:
    """An instance of dataclass ``cls`` with the fields given in ``mapping``; defaults for the rest.

    Unknown keys are an error naming ``section/key`` so a misspelt parameter is not ignored.
    Lists become tuples, numbers take their field's type, nested dataclass fields are built
    recursively. The result's
    ``validate()`` runs when it has one.
    """
    mapping = dict(mapping or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(f'{section}/{k}' for k in unknown)}; "
                         f"known: {', '.join(sorted(fields))}")
    values = {}
    for name, value in mapping.items():
        default = _default(fields[name])
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            value = from_mapping(type(default), value, f"{section}/{name}")
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        elif type(default) in (int, float) and isinstance(value, (int, float, str)) and not isinstance(value, bool):
            value = _number(type(default), value, f"{section}/{name}")
        values[name] = value
    instance = cls(**values)
    if hasattr(instance, "validate"):
        instance.validate()
    return instance


def _number(kind: type, value, name: str):
    """YAML reads 5.0e6 (no sign after e) as a string, and 1 for a float field as an int."""
    try:
        number = kind(float(value)) if kind is int and isinstance(value, str) else kind(value)
    except ValueError as error:
        raise ValueError(f"parameter '{name}' = {value!r} is not a number") from error
    if kind is int and number != float(value):
        raise ValueError(f"parameter '{name}' = {value!r} must be a whole number")
    return number


def _default(field: dataclasses.Field):
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def load_yaml(path: str) -> dict:
    with open(path, encoding="utf-8") as stream:
        return yaml.safe_load(stream) or {}
