"""``key=value`` command-line overrides, parsed and checked against the keys a command accepts."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = ["apply_overrides", "deep_merge", "parse_overrides", "with_config_file"]


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["seed=3", "terrain=rough", "depth.width=64"]`` -> ``{"seed": 3, ...}``.

    Values are read as YAML scalars (``3`` -> int, ``0.5`` -> float, ``true`` -> bool,
    ``[1, 2]`` -> list); dotted keys stay dotted (:func:`apply_overrides` nests them).

    Raises:
        ValueError: an item without ``=`` or with an empty key.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected overrides of the form key=value, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError:
            out[key.strip()] = value
    return out


def apply_overrides(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``overrides`` (dotted keys allowed) into a copy of nested ``defaults``.

    Raises:
        ValueError: a key that ``defaults`` does not have; the message lists the valid keys.
    """

    def copy(d: Mapping[str, Any]) -> dict[str, Any]:
        return {k: copy(v) if isinstance(v, Mapping) else v for k, v in d.items()}

    merged = copy(defaults)
    for dotted, value in overrides.items():
        node = merged
        parts = dotted.split(".")
        for i, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                valid = sorted(_flat_keys(defaults))
                raise ValueError(f"unknown setting {dotted!r}: expected one of {valid}")
            if i == len(parts) - 1:
                node[part] = value
            else:
                node = node[part]
    return merged


def _flat_keys(d: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            keys += _flat_keys(v, f"{prefix}{k}.")
        else:
            keys.append(f"{prefix}{k}")
    return keys


def deep_merge(base: Mapping[str, Any], new: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """``new`` merged into a copy of ``base`` group by group (a group named in ``new`` keeps the
    keys it does not mention).

    Raises:
        ValueError: a key ``base`` does not have; the message lists the valid keys.
    """
    out = dict(base)
    for k, v in new.items():
        if k not in base:
            valid = sorted(_flat_keys(base, where))
            raise ValueError(f"unknown setting {where + k!r}: expected one of {valid}")
        out[k] = (
            deep_merge(base[k], v, f"{where}{k}.")
            if isinstance(base[k], Mapping) and isinstance(v, Mapping)
            else v
        )
    return out


def with_config_file(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The defaults, then ``config=path.yaml`` (if given; merged group by group), then the
    other ``key=value`` overrides.

    Raises:
        ValueError: a missing or malformed config file, an unknown key.
    """
    overrides = dict(overrides)
    path = overrides.pop("config", None)
    cfg: Mapping[str, Any] = defaults
    if path is not None:
        p = Path(str(path))
        if not p.is_file():
            raise ValueError(f"config file not found: {str(p)!r}")
        loaded = yaml.safe_load(p.read_text()) or {}
        if not isinstance(loaded, dict):
            raise ValueError(f"config file {str(p)!r}: expected a mapping of settings")
        cfg = deep_merge(defaults, loaded)
    return apply_overrides(cfg, overrides)
