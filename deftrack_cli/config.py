"""Configuration: built-in presets overlaid by a user's TOML file, then by command-line options.

The effective configuration is a nested mapping of plain values (what ``deftrack config``
prints as TOML).  Each part of the program reads its own section into its own typed dataclass
(``observer``, ``contact``, ``control``, ``phases``, ``sim``, ...) so that this module knows no
part's details.  Presets live in ``deftrack_cli/presets/<name>.toml``; ``default`` is always the
base, other presets only list what they change.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from deftrack_cli.errors import ConfigError

Config = dict[str, Any]


def preset_names() -> list[str]:
    files = resources.files("deftrack_cli") / "presets"
    return sorted(p.name.removesuffix(".toml") for p in files.iterdir() if p.name.endswith(".toml"))


def _load_preset(name: str) -> Config:
    files = resources.files("deftrack_cli") / "presets"
    resource = files / f"{name}.toml"
    if not resource.is_file():
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(preset_names())}")
    return tomllib.loads(resource.read_text(encoding="utf-8"))


def merge(base: Mapping[str, Any], override: Mapping[str, Any], where: str = "") -> Config:
    """Deep-merge ``override`` into ``base``; unknown keys are an error (catches typos)."""
    out: Config = {k: (merge(v, {}, f"{where}{k}.") if isinstance(v, Mapping) else v) for k, v in base.items()}
    for key, value in override.items():
        if key not in base:
            known = ", ".join(sorted(base)) or "none"
            raise ConfigError(f"unknown configuration key {where}{key} (known here: {known})")
        if isinstance(base[key], Mapping):
            if not isinstance(value, Mapping):
                raise ConfigError(f"configuration key {where}{key} must be a table, got {value!r}")
            out[key] = merge(base[key], value, f"{where}{key}.")
        else:
            out[key] = _coerce(value, base[key], f"{where}{key}")
    return out


def _coerce(value: Any, like: Any, key: str) -> Any:
    if isinstance(like, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"configuration key {key} must be true or false, got {value!r}")
        return value
    if isinstance(like, int | float) and not isinstance(like, bool):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"configuration key {key} must be a number, got {value!r}")
        return float(value) if isinstance(like, float) else value
    if like == "auto" and isinstance(value, bool):
        return value  # a setting whose default is "auto" is a choice of true, false or "auto"
    if isinstance(like, str) and not isinstance(value, str):
        raise ConfigError(f"configuration key {key} must be a string, got {value!r}")
    if isinstance(like, list) and not isinstance(value, list):
        raise ConfigError(f"configuration key {key} must be a list, got {value!r}")
    return value


def load_config(path: str | Path | None = None, preset: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> Config:
    """Effective configuration: ``default`` preset, then ``preset``, then the file, then ``overrides``.

    ``overrides`` uses dotted keys (``{"control.deformation_m": 0.002}``), as command-line options do.
    """
    config = _load_preset("default")
    file_data: Config = {}
    if path is not None:
        path = Path(path)
        try:
            file_data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{path}: configuration file not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"{path}: not valid TOML ({err})") from None
    chosen = preset or file_data.pop("preset", None)
    if chosen and chosen != "default":
        config = merge(config, _load_preset(str(chosen)))
    config = merge(config, file_data, "")
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        nested: Config = {}
        cursor = nested
        parts = dotted.split(".")
        for part in parts[:-1]:
            cursor = cursor.setdefault(part, {})
        cursor[parts[-1]] = value
        config = merge(config, nested)
    config["preset"] = str(chosen or "default")
    return config


def vector3(value: Any, what: str) -> Any:
    """A per-axis setting as a (3,) float64 array: one number for all axes, three numbers, or "a,b,c".

    Raises ConfigError naming ``what`` (e.g. ``[observer] initial_stiffness_n_per_m``) otherwise.
    """
    import numpy as np

    try:
        if isinstance(value, str):
            value = [float(v) for v in value.replace(";", ",").split(",") if v.strip()]
        if isinstance(value, bool):
            raise TypeError
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number or 3 numbers, got {value!r}") from None
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ConfigError(f"{what} must be a number or 3 numbers, got {value!r}")
    return arr


def known_fields(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of a configuration section that are fields of the dataclass ``cls``.

    The section may carry keys read by other parts (presets list everything); the dataclass takes its own.
    """
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in names}


def section(config: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    value = config.get(name)
    if not isinstance(value, Mapping):
        raise ConfigError(f"configuration has no [{name}] section")
    return value


def to_toml(config: Mapping[str, Any]) -> str:
    """Render a nested mapping as TOML (tables after scalars, as TOML requires)."""
    lines: list[str] = []

    def emit(table: Mapping[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
        tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
        if prefix and scalars:
            lines.append(f"\n[{prefix}]")
        for key, value in scalars.items():
            lines.append(f"{key} = {_toml_value(value)}")
        for key, value in tables.items():
            emit(value, f"{prefix}.{key}" if prefix else key)

    emit(config, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot render {value!r} as TOML")


def effective_toml(path: str | Path | None = None, preset: str | None = None) -> str:
    """What ``deftrack config`` prints: the effective configuration as TOML, preset name first."""
    config = load_config(path, preset)
    name = config.pop("preset")
    return f'preset = "{name}"\n\n' + to_toml(config)
