"""Dataclass configs from TOML or YAML files: unknown keys are errors, not silent defaults."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import ConfigError

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib


# The annotations a setting's value is checked against (others are left to the config's check).
_TYPES = {"str": (str,), "int": (int,), "float": (int, float), "bool": (bool,),
          "dict": (dict,), "list": (list,)}


def _wrong_type(f: dataclasses.Field, value) -> str | None:
    """Why `value` does not fit field `f`'s annotation (e.g. "str | list"), or None."""
    names = [n.strip() for n in str(f.type).split("|")]
    if not all(n in _TYPES for n in names):
        return None
    # A bool is an int to Python, but `steps = true` is a mistake.
    if any(isinstance(value, _TYPES[n]) and not (isinstance(value, bool) and n != "bool")
           for n in names):
        return None
    return f"{f.name} must be {' or '.join(names)}, not {type(value).__name__} {value!r}"


def load_config(cls, path, section: str):
    """An instance of dataclass `cls` from the file's `[section]` table (or its top level)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such config file")
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError:
                raise ConfigError("YAML configs need PyYAML; use TOML") from None
            raw = yaml.safe_load(p.read_text()) or {}
        else:
            raw = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, ValueError) as e:
        raise ConfigError(f"{p}: not a valid config ({e})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: a config is a table of settings, not a {type(raw).__name__}")
    raw = raw.get(section, raw)
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: [{section}] must be a table of settings, not "
                          f"{type(raw).__name__} {raw!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ConfigError(f"{p}: unknown setting(s) {', '.join(unknown)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in raw.items():
        why = _wrong_type(fields[key], value)
        if why:
            raise ConfigError(f"{p}: {why}")
    try:
        cfg = cls(**raw)
    except TypeError as e:
        raise ConfigError(f"{p}: {e}") from None
    cfg.check()
    return cfg
