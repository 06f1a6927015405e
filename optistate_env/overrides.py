"""``key=value`` command-line overrides, parsed and checked against the keys a command accepts.

Every value is checked against the type of its default (:func:`check_types`), so a command that
merges its settings with :func:`with_config_file` or :func:`apply_overrides` refuses
``seconds=abc`` with ``seconds: expected a number, got 'abc'`` before any work. By the type of
the default (values are converted to it where that loses nothing):

- ``bool``: ``true`` or ``false`` (YAML's spellings), e.g. ``depth=false``;
- ``int``: an integer, or a whole number written as ``1e4`` or ``2.0``, e.g. ``seed=3``;
- ``float``: any finite number, also ``1e-5`` (which YAML reads as text), e.g. ``lr=1e-5``;
- a list of one type: a YAML list or comma-separated items, each checked, e.g. ``seeds=0,1,2``;
- a group (mapping): a mapping of that group's keys (from a config file);
- ``str``: text (a number is taken as its text), or whatever else the command checks itself
  (``command=[0.3, 0, 0]``), e.g. ``robot=a.xml``;
- ``None``: anything (the command checks the value itself).

``optional`` names settings that may also be ``null`` (None), with an example value of the type
they take otherwise (``{"optim.grad_clip": 1.0}``): a ``None`` default gets a type this way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "apply_overrides",
    "check_range",
    "check_types",
    "check_value",
    "deep_merge",
    "flat_settings",
    "parse_overrides",
    "read_config_file",
    "with_config_file",
]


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


def apply_overrides(
    defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
    optional: Mapping[str, Any] | None = None,
    *,
    base: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Merge ``overrides`` (dotted keys allowed) into a copy of nested ``defaults`` (or of
    ``base``, settings already merged over them), then check every value's type against
    ``defaults`` (:func:`check_types`).

    Raises:
        ValueError: a key that ``defaults`` does not have (the message lists the valid keys), or
            a value of the wrong type (the message names the key and the type).
    """

    def copy(d: Mapping[str, Any]) -> dict[str, Any]:
        return {k: copy(v) if isinstance(v, Mapping) else v for k, v in d.items()}

    merged = copy(defaults if base is None else base)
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
    return check_types(defaults, merged, optional)


def _flat_keys(d: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            keys += _flat_keys(v, f"{prefix}{k}.")
        else:
            keys.append(f"{prefix}{k}")
    return keys


def flat_settings(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"optim": {"lr": 1e-5}}`` -> ``{"optim.lr": 1e-5}`` (every leaf by its dotted key)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            out.update(flat_settings(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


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
            raise ValueError(f"unknown setting {where + str(k)!r}: expected one of {valid}")
        out[k] = (
            deep_merge(base[k], v, f"{where}{k}.")
            if isinstance(base[k], Mapping) and isinstance(v, Mapping)
            else v
        )
    return out


def with_config_file(
    defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
    optional: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The defaults, then ``config=path.yaml`` (if given; merged group by group), then the
    other ``key=value`` overrides; every value checked against its default's type.

    Raises:
        ValueError: a missing or malformed config file (the message names the file, line and
            problem), an unknown key, a value of the wrong type.
    """
    overrides = dict(overrides)
    path = overrides.pop("config", None)
    cfg: Mapping[str, Any] = defaults
    if path is not None:
        cfg = deep_merge(defaults, read_config_file(path))
    return apply_overrides(defaults, overrides, optional, base=cfg)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The mapping of settings in a YAML file.

    Raises:
        ValueError: no such file, malformed YAML (``config file 'bad.yaml', line 3, column 9:
            expected ',' or ']', but got '<stream end>'``), or YAML that is not a mapping.
    """
    p = Path(str(path))
    if not p.is_file():
        raise ValueError(f"config file not found: {str(p)!r}")
    try:
        loaded = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"config file {str(p)!r}{_yaml_where(exc)}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"config file {str(p)!r}: not a text file ({exc.reason})") from None
    if not isinstance(loaded, dict):
        raise ValueError(
            f"config file {str(p)!r}: expected a mapping of settings (key: value lines), "
            f"got a {type(loaded).__name__}"
        )
    return loaded


def _yaml_where(exc: yaml.YAMLError) -> str:
    """``", line 3, column 9: malformed YAML: <problem>"`` from a PyYAML error (1-based)."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    context, cmark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
    what = " ".join(str(problem).split())
    if context:
        began = f" at line {cmark.line + 1}, column {cmark.column + 1}" if cmark else ""
        what += f" ({context}{began})"
    where = f", line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{where}: malformed YAML: {what}"


# -- typed values ----------------------------------------------------------------------------
_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def check_types(
    defaults: Mapping[str, Any], cfg: Mapping[str, Any], optional: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """``cfg`` with every value checked against the type of its default in ``defaults`` and
    converted to it where that loses nothing (the table in the module docstring).

    Args:
        defaults: the command's defaults (nested groups allowed).
        cfg: the merged settings, the same keys as ``defaults``.
        optional: dotted keys that may be ``None``, each with an example value of its type.

    Raises:
        ValueError: ``"seconds: expected a number, got 'abc'"``: the dotted key, the type
            expected and the value that came.
    """
    optional = dict(optional or {})
    return _check_group(defaults, cfg, "", optional)


def _check_group(
    defaults: Mapping[str, Any], cfg: Mapping[str, Any], where: str, optional: dict[str, Any]
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        key = f"{where}{k}"
        if k not in defaults:  # a key the caller added itself (no type known)
            out[k] = v
            continue
        default = defaults[k]
        if isinstance(default, Mapping) and default:
            if not isinstance(v, Mapping):
                names = ", ".join(f"{key}.{s}" for s in default)
                raise ValueError(f"{key}: expected a group of settings ({names}), got {v!r}")
            out[k] = _check_group(default, v, f"{key}.", optional)
        elif key in optional:
            out[k] = None if v is None else check_value(key, optional[key], v, nullable=True)
        else:
            out[k] = check_value(key, default, v)
    return out


def check_value(key: str, default: Any, value: Any, *, nullable: bool = False) -> Any:
    """``value`` checked against (and converted to) the type of ``default``.

    Raises:
        ValueError: ``"{key}: expected <type>, got <value>"``.
    """
    null = " (or null)" if nullable else ""
    if default is None:
        return value
    if isinstance(default, str):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)  # robot=123 is the file name "123"
        return value
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"{key}: expected true or false{null}, got {value!r}")
    if isinstance(default, (int, float)):
        number = _number(value, int if isinstance(default, int) else float)
        if number is None:
            raise ValueError(f"{key}: expected {_TYPE_NAMES[type(default)]}{null}, got {value!r}")
        return number
    if isinstance(default, (list, tuple)):
        kinds = {type(d) for d in default}
        if len(kinds) != 1 or not kinds <= {bool, int, float, str}:
            return value  # mixed or empty: no item type to check
        item = default[0]
        items = value
        if isinstance(value, str):
            items = [s.strip() for s in value.strip().strip("[]").split(",") if s.strip()]
            items = [_yaml_scalar(s) for s in items]
        elif not isinstance(value, (list, tuple)):
            items = [value]
        kind = type(item)
        try:
            return [check_value(key, item, x) for x in items]
        except ValueError:
            example = ",".join(str(d).lower() if kind is bool else str(d) for d in default)
            what = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}[kind]
            raise ValueError(
                f"{key}: expected a list of {what}{null} (e.g. {example}), got {value!r}"
            ) from None
    return value


def _yaml_scalar(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _number(value: Any, kind: type) -> int | float | None:
    """``value`` as a finite ``kind`` (int: whole numbers only), or None if it is not one."""
    if isinstance(value, bool):
        return None
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            return None
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            return None
        return int(value)
    return float(value)


def check_range(
    key: str,
    value: Any,
    *,
    at_least: float | None = None,
    at_most: float | None = None,
    above: float | None = None,
    below: float | None = None,
    nullable: bool = False,
) -> Any:
    """``value`` if it is a number within the bounds (``at_least``/``at_most`` inclusive,
    ``above``/``below`` exclusive), else ``ValueError("optim.steps: expected an integer ≥ 1,
    got -1")`` ("an integer" where the value is an int, else "a number").

    Returns:
        the value, unchanged.
    """
    if value is None and nullable:
        return value
    integer = isinstance(value, int) and not isinstance(value, bool)
    parts = []
    if at_least is not None:
        parts.append(f"≥ {at_least:g}")
    if above is not None:
        parts.append(f"> {above:g}")
    if at_most is not None:
        parts.append(f"≤ {at_most:g}")
    if below is not None:
        parts.append(f"< {below:g}")
    kind = "an integer" if integer else "a number"
    null = " (or null)" if nullable else ""
    expected = f"{kind} {' and '.join(parts)}{null}".rstrip()
    ok = (
        not isinstance(value, bool)
        and isinstance(value, (int, float))
        and math.isfinite(value)
        and (at_least is None or value >= at_least)
        and (above is None or value > above)
        and (at_most is None or value <= at_most)
        and (below is None or value < below)
    )
    if not ok:
        raise ValueError(f"{key}: expected {expected}, got {value!r}")
    return value
