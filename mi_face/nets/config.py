"""Dataclass configs from TOML or YAML files: unknown keys are errors, not silent defaults."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import ConfigError

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib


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
    raw = raw.get(section, raw)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ConfigError(f"{p}: unknown setting(s) {', '.join(unknown)}")
    try:
        cfg = cls(**raw)
    except TypeError as e:
        raise ConfigError(f"{p}: {e}") from None
    cfg.check()
    return cfg
