"""Typed stage parameters: dataclass fields, with a flag for those that do not change results.

A stage's parameter class is a frozen dataclass. Fields made with :func:`setting` are part of the
cache key; fields made with :func:`runtime` (threads, device, log level…) are not, so changing
them never recomputes anything. A setting made with ``only_if="switch"`` counts only while the
boolean setting ``switch`` is true: the stage never reads it otherwise, so changing it then does
not recompute anything either.

A library can declare its settings once, on its own (nested) config dataclasses, and a stage
derive its flat parameter class from them with :func:`flat_params`; :func:`nested_config` builds
the library's config back from the stage's parameters.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from typing import Any

from capture2mesh.errors import InputError

_CACHE_KEY = "cache_key"
_HELP = "help"
_ONLY_IF = "only_if"
_RANGE = "range"
_NAME = "name"

Bound = float | None


def setting(default: Any, help: str, only_if: str | None = None, *,
            minimum: Bound = None, maximum: Bound = None, name: str | None = None) -> Any:
    """A parameter that changes the stage's result: part of the cache key (while the boolean
    setting named by `only_if`, if any, is true). `name`: on a nested config's field, its name
    among the stage's flat parameters, where the field's own name would be ambiguous there."""
    return dataclasses.field(default=default, metadata={_CACHE_KEY: True, _HELP: help, _ONLY_IF: only_if,
                                                        _RANGE: (minimum, maximum), _NAME: name})


def runtime(default: Any, help: str, *, minimum: Bound = None, maximum: Bound = None) -> Any:
    """A parameter that only changes how the stage runs (speed, logging), never its result."""
    return dataclasses.field(default=default, metadata={_CACHE_KEY: False, _HELP: help,
                                                        _RANGE: (minimum, maximum)})


def _settings_of(config_type: type) -> list[tuple[dataclasses.Field, Any]]:
    """(field, type) of every field made with setting() or runtime() in `config_type` and the
    dataclasses nested in it, in declaration order."""
    hints = typing.get_type_hints(config_type)
    found = []
    for field in dataclasses.fields(config_type):
        if dataclasses.is_dataclass(hints[field.name]):
            found += _settings_of(hints[field.name])
        elif _HELP in field.metadata:
            found.append((field, hints[field.name]))
    return found


def flat_name(field: dataclasses.Field) -> str:
    """A nested config field's name among a stage's flat parameters."""
    return field.metadata.get(_NAME) or field.name


def flat_params(name: str, config_type: type, module: str, extra: type | None = None) -> type:
    """A frozen dataclass with one field per setting declared in `config_type`'s tree (by
    flat_name: its default, help, range and switch carried over), then the fields of the
    dataclass `extra` (the stage's own, e.g. runtime choices)."""
    rows, seen = [], set()
    for field, annotation in _settings_of(config_type):
        key = flat_name(field)
        if key in seen:
            raise TypeError(f"{config_type.__name__}: two settings are named {key!r}; give one a name=")
        seen.add(key)
        rows.append((key, annotation, dataclasses.field(default=field.default, metadata=field.metadata)))
    if extra is not None:
        hints = typing.get_type_hints(extra)
        rows += [(f.name, hints[f.name], dataclasses.field(default=f.default, metadata=f.metadata))
                 for f in dataclasses.fields(extra)]
    made = dataclasses.make_dataclass(name, rows, frozen=True)
    made.__module__ = module  # where pickle finds it: the stage module assigns it to `name`
    made.__doc__ = f"The settings of {config_type.__name__} (declared there), flat." + (
        f" Then {extra.__name__}'s." if extra is not None else "")
    return made


def nested_config(config_type: type, params: Any) -> Any:
    """`config_type` with each of its settings taken from `params` (a flat_params instance); a
    setting whose switch is off takes its default, as it is out of the cache key."""
    hints = typing.get_type_hints(config_type)
    values = {}
    for field in dataclasses.fields(config_type):
        if dataclasses.is_dataclass(hints[field.name]):
            values[field.name] = nested_config(hints[field.name], params)
        elif _HELP in field.metadata:
            key = flat_name(field)
            values[field.name] = getattr(params, key) if _switched_on(params, field) else field.default
    return config_type(**values)


def value_range(field: dataclasses.Field) -> tuple[Bound, Bound]:
    """The (minimum, maximum) a field declared; (None, None) for one that declared none."""
    return field.metadata.get(_RANGE, (None, None))


def range_text(field: dataclasses.Field) -> str:
    """The range in words ("1 to 100000", "≥ 0"), or "" when the field declared none."""
    low, high = (_number_text(bound) for bound in value_range(field))
    if low and high:
        return f"{low} to {high}"
    if low:
        return f"≥ {low}"
    return f"≤ {high}" if high else ""


def _number_text(value: Bound) -> str:
    if value is None:
        return ""
    return f"{int(value):,}" if float(value).is_integer() else f"{value:g}"


def _check_range(field: dataclasses.Field, value: Any, where: str) -> None:
    low, high = value_range(field)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if (low is not None and value < low) or (high is not None and value > high) or value != value:
        raise InputError(f"Bad value {value!r} for '{where}': the valid range is {range_text(field)}.",
                         f"Set '{where}' within that range, or leave it out for its default "
                         f"({field.default!r}).")


def describe(params_type: type) -> list[dict[str, Any]]:
    """One row per parameter: name, type, default, whether it invalidates the cache, help."""
    hints = typing.get_type_hints(params_type)
    rows = []
    for field in dataclasses.fields(params_type):
        rows.append(
            {
                "name": field.name,
                "type": _type_name(hints[field.name]),
                "default": field.default,
                "invalidates_cache": field.metadata.get(_CACHE_KEY, True),
                "only_if": field.metadata.get(_ONLY_IF),
                "range": range_text(field),
                "help": field.metadata.get(_HELP, ""),
            }
        )
    return rows


def cache_relevant(params: Any) -> dict[str, Any]:
    """The parameter values that enter the cache key, as JSON-ready data."""
    return {
        field.name: to_jsonable(getattr(params, field.name))
        for field in dataclasses.fields(params)
        if field.metadata.get(_CACHE_KEY, True) and _switched_on(params, field)
    }


def _switched_on(params: Any, field: dataclasses.Field) -> bool:
    """Whether the switch a setting depends on (its `only_if`) is on; true for one with none."""
    switch = field.metadata.get(_ONLY_IF)
    if switch is None:
        return True
    value = getattr(params, switch, None)
    if not isinstance(value, bool):  # a stage's own mistake, caught by any run of it
        raise TypeError(f"{type(params).__name__}.{field.name}: only_if names {switch!r}, not a boolean setting")
    return value


def as_dict(params: Any) -> dict[str, Any]:
    return {f.name: to_jsonable(getattr(params, f.name)) for f in dataclasses.fields(params)}


def to_jsonable(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (tuple, list)):
        return [to_jsonable(v) for v in value]
    return value


def build(params_type: type, values: dict[str, Any], where: str) -> Any:
    """Make a params instance from already-typed values (a preset) or strings (the CLI)."""
    hints = typing.get_type_hints(params_type)
    known = {f.name: f for f in dataclasses.fields(params_type)}
    converted = {}
    for name, value in values.items():
        if name not in known:
            raise InputError(
                f"Unknown parameter '{where}.{name}'.",
                f"Valid parameters of '{where}': {', '.join(sorted(known))}.",
            )
        converted[name] = parse_value(hints[name], value, f"{where}.{name}")
        _check_range(known[name], converted[name], f"{where}.{name}")
    return params_type(**converted)


def parse_value(annotation: Any, value: Any, where: str) -> Any:
    """Convert `value` (often a CLI string) to the annotated type, or explain why it cannot be."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return parse_value(arg, value, where)
            except InputError as err:
                errors.append(err.cause)
        raise InputError(f"Bad value {value!r} for '{where}'.", " ".join(errors))
    if origin is typing.Literal:
        for choice in args:
            if value == choice or str(value) == str(choice):
                return choice
        raise InputError(
            f"Bad value {value!r} for '{where}'.",
            f"Choose one of: {', '.join(map(str, args))}.",
        )
    if origin in (tuple, list):
        items = value.split(",") if isinstance(value, str) else list(value)
        item_type = args[0] if args else str
        parsed = [parse_value(item_type, item.strip() if isinstance(item, str) else item, where)
                  for item in items if not (isinstance(item, str) and item.strip() == "")]
        return tuple(parsed) if origin is tuple else parsed
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        try:
            return annotation(value)
        except ValueError:
            choices = ", ".join(str(m.value) for m in annotation)
            raise InputError(f"Bad value {value!r} for '{where}'.", f"Choose one of: {choices}.")
    if annotation is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise InputError(f"Bad value {value!r} for '{where}'.", "Use true or false.")
    if annotation in (int, float, str):
        if annotation is int and isinstance(value, float) and not value.is_integer():
            raise InputError(f"Bad value {value!r} for '{where}'.", "It must be a whole number.")
        try:
            return annotation(value)
        except (TypeError, ValueError):
            raise InputError(
                f"Bad value {value!r} for '{where}'.", f"It must be of type {annotation.__name__}."
            )
    return value


def _type_name(annotation: Any) -> str:
    if typing.get_origin(annotation) is typing.Literal:
        return "|".join(map(str, typing.get_args(annotation)))
    return getattr(annotation, "__name__", str(annotation).replace("typing.", ""))
