"""Named configuration presets and YAML overrides (after hloc's ``confs`` dicts).

A top-level config (``BuildConfig``, ``LocalizerConfig``) has a dict of named presets next to it
(``BUILD_CONFS``, ``LOCALIZER_CONFS``). A run picks one by name and may override any field, nested
ones too, from a YAML (or JSON) file::

    config = resolve(LOCALIZER_CONFS, "effects", "overrides.yaml")

    # overrides.yaml: only the fields that change
    min_inliers: 60
    pnp:
      ransac_max_error_px: 6.0

:func:`to_dict` writes a config as JSON-ready data (a bundle's manifest keeps the build's);
:func:`from_dict` reads it back, checking every key and type, so a dump is itself a valid
override file. Every mistake is an :class:`~evac.core.errors.EvacError` naming the key.
"""

from __future__ import annotations

import dataclasses
import sys
import types
import typing
from enum import Enum
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

from evac.core.errors import EvacError

T = TypeVar("T")


class ConfigError(EvacError):
    """An unknown preset, an unreadable override file, an unknown key or a value of the wrong type."""


def resolve(confs: Mapping[str, T], name: str, config_file: str | Path | None = None) -> T:
    """The preset ``name`` of ``confs`` with the overrides of ``config_file`` (YAML or JSON) applied.

    Arguments:
        confs: named presets, all instances of one dataclass.
        name: which preset.
        config_file: a mapping of field names to new values; nested dataclasses take nested mappings
            and are merged field by field onto the preset's. None: the preset as it is.
    Raises:
        ConfigError: unknown preset, unreadable or malformed file, unknown key, wrong type.
    """
    if name not in confs:
        raise ConfigError(f"unknown preset {name!r}; choose from {', '.join(confs)}")
    preset = confs[name]
    if config_file is None:
        return preset
    return from_dict(type(preset), load_overrides(config_file), base=preset, source=str(config_file))


def load_overrides(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML (or JSON) override file; an empty file is no overrides."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read config file {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys, got {type(data).__name__}")
    return data


def to_dict(config: Any) -> Any:
    """A dataclass (nested ones too) as JSON-ready data: enums by value, tuples as lists, paths as str."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, Enum):
        return config.value
    if isinstance(config, Path):
        return str(config)
    if isinstance(config, (list, tuple)):
        return [to_dict(item) for item in config]
    if isinstance(config, dict):
        return {str(key): to_dict(value) for key, value in config.items()}
    return config


def from_dict(cls: type[T], data: Mapping[str, Any], *, base: T | None = None, source: str = "config") -> T:
    """An instance of dataclass ``cls`` from ``data`` (as :func:`to_dict` writes it), on top of ``base``.

    Arguments:
        cls: the dataclass.
        data: field name -> value; a nested dataclass field takes a mapping (merged onto the base's value).
        base: values of the fields ``data`` leaves out; None: the class defaults.
        source: named in error messages (e.g. the file the data came from).
    Raises:
        ConfigError: a key that is not a field (the message lists the valid ones), a value of the wrong
            type, or a required field without a value.
    """
    return _from_dict(cls, data, base, source, "")


def _from_dict(cls: type, data: Any, base: Any, source: str, where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: {where.rstrip('.') or 'the config'} must be a mapping of "
                          f"{cls.__name__} fields, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [key for key in data if key not in fields]
    if unknown:
        raise ConfigError(f"{source}: unknown key {where}{unknown[0]!s} in {cls.__name__}; valid keys: "
                          f"{', '.join(fields)}")
    hints = _type_hints(cls)
    changes = {}
    for key, value in data.items():
        current = getattr(base, key) if base is not None else _default(fields[key])
        changes[key] = _convert(value, hints.get(key, Any), current, source, f"{where}{key}")
    if base is not None:
        return dataclasses.replace(base, **changes)
    missing = [name for name, f in fields.items() if name not in changes and _default(f) is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{source}: {cls.__name__} needs {where}{missing[0]}")
    return cls(**changes)


def _type_hints(cls: type) -> dict[str, Any]:
    """The fields' types; a field whose annotation does not evaluate (a name imported only for type
    checking) is taken as it comes."""
    try:
        return typing.get_type_hints(cls)
    except Exception:
        pass
    hints: dict[str, Any] = {}
    for klass in reversed(cls.__mro__):
        module = sys.modules.get(klass.__module__)
        namespace = vars(module) if module is not None else {}
        for name, annotation in vars(klass).get("__annotations__", {}).items():
            if isinstance(annotation, str):
                try:
                    annotation = eval(annotation, namespace, dict(vars(klass)))  # noqa: S307 (annotations only)
                except Exception:
                    annotation = Any
            hints[name] = annotation
    return hints


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _convert(value: Any, hint: Any, current: Any, source: str, where: str) -> Any:
    """``value`` as type ``hint``, or a ConfigError naming ``where``."""
    if hint is Any:
        return value
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _convert(value, option, current, source, where)
            except ConfigError as err:
                errors.append(err)
        if len(options) == 1:
            raise errors[0]
        raise ConfigError(f"{source}: {where} must be {_type_name(hint)}, got {value!r}")
    if dataclasses.is_dataclass(hint):
        base = current if isinstance(current, hint) else None
        return _from_dict(hint, value, base, source, f"{where}.")
    if isinstance(hint, type) and issubclass(hint, Enum):
        try:
            return hint(value)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in hint)
            raise ConfigError(f"{source}: {where} must be one of {choices}, got {value!r}") from None
    if origin is tuple or origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{source}: {where} must be a list ({_type_name(hint)}), got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis and len(args) != len(value):
            raise ConfigError(f"{source}: {where} must have {len(args)} items, got {len(value)}")
        item_types = [args[0]] * len(value) if origin is list or (args and args[-1] is Ellipsis) else \
            list(args) or [Any] * len(value)
        items = [_convert(v, t, None, source, f"{where}[{i}]") for i, (v, t) in enumerate(zip(value, item_types))]
        return tuple(items) if origin is tuple else items
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: {where} must be a mapping, got {value!r}")
        return dict(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {where} must be a string, got {value!r}")
        return value
    if isinstance(hint, type) and issubclass(hint, Path):
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"{source}: {where} must be a path, got {value!r}")
        return Path(value)
    if isinstance(hint, type) and not isinstance(value, hint):
        raise ConfigError(f"{source}: {where} must be {_type_name(hint)}, got {value!r}")
    return value


def _type_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")
