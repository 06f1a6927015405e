"""``key=value`` command-line overrides, parsed and checked against the keys a command accepts."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import yaml

__all__ = ["apply_overrides", "parse_overrides"]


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
