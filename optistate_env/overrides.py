"""Every command's settings: ``key=value`` overrides and ``config=FILE.yaml`` merged over the
command's defaults by OmegaConf, and typed by a structured config.

A command's settings have a schema, a structured config (a dataclass giving every setting's
type): the training recipes' are written out in :mod:`trainers.config`; every other command's
is made from its defaults by :func:`settings_schema` (each setting typed by its default, or by
the type the command names where the default cannot say: a ``None`` default, or a setting that
takes several kinds of value). :func:`make_settings` builds the settings a command runs with:

1. the schema's defaults (or ``base``, complete settings such as a recipe file's),
2. ``config=FILE.yaml`` if given (merged group by group: a group keeps the keys FILE leaves out),
3. the other ``key=value`` overrides (dotted keys: ``optim.lr=1e-3``),

each layer merged with ``OmegaConf.merge`` and so validated against the schema as it comes, and
returns plain dicts and lists (``OmegaConf.to_container``). Before OmegaConf sees a value, the
command line's spellings are read as the setting's type (values are converted where that loses
nothing):

- ``bool``: ``true`` or ``false`` only (OmegaConf alone would take ``1`` or ``yes``);
- ``int``: an integer, or a whole number written ``2e3`` or ``2.0``, e.g. ``seed=3``;
- ``float``: any finite number, also ``1e-5`` (which YAML reads as text), e.g. ``lr=1e-5``;
- ``str``: text; a number or ``true``/``false`` is taken as its text (``robot=123``);
- ``list[T]``: a YAML list, comma-separated text or one item, each item checked (``seeds=0,1``);
- ``str | list[T]``: text as it is, or a list of ``T`` (``command=[0.3, 0, 0]``);
- ``T | None``: also ``null``; ``Any``: anything (the command checks it);
- a group: a mapping of the group's keys (from a config file).

An unknown key or a value of the wrong type is a ``ValueError`` of one line naming the key and
the type expected (``seconds: expected a number, got 'abc'``; ``unknown setting 'speed':
expected one of [...]``). The command line itself is :func:`parse_overrides`' (YAML scalars);
Hydra's override grammar is not used: it reads ``a,b`` as a sweep where these commands read a
list.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

__all__ = [
    "SettingType",
    "check_range",
    "flat_settings",
    "make_settings",
    "optional_examples",
    "parse_overrides",
    "read_config_file",
    "setting_types",
    "settings_schema",
    "with_config_file",
]


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["seed=3", "terrain=rough", "depth.width=64"]`` -> ``{"seed": 3, ...}``.

    Values are read as YAML scalars (``3`` -> int, ``0.5`` -> float, ``true`` -> bool,
    ``[1, 2]`` -> list); dotted keys stay dotted (:func:`make_settings` nests them).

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


def flat_settings(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"optim": {"lr": 1e-5}}`` -> ``{"optim.lr": 1e-5}`` (every leaf by its dotted key)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            out.update(flat_settings(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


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


# -- the type of a setting ---------------------------------------------------------------------
_PRIMITIVES = (bool, int, float, str)
_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_PLURAL = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}
_DECLARED = "optistate_type"  # field metadata: the declared type, where OmegaConf holds Any


@dataclasses.dataclass(frozen=True)
class SettingType:
    """A setting's type as the checks read it: one value (``scalar``), a list (``items``), text
    or a list (both), a group, or anything."""

    scalar: type | None = None  # one value's type: bool, int, float or str
    items: Any = None  # a list's item type (bool, int, float, str; Any: unchecked); None: no list
    optional: bool = False  # null is allowed too
    group: type | None = None  # a group's dataclass
    anything: bool = False  # Any: not checked (the command checks it)


def _setting_type(hint: Any) -> SettingType:
    if hint is Any:
        return SettingType(anything=True)
    if dataclasses.is_dataclass(hint):
        return SettingType(group=hint)  # type: ignore[arg-type]
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    parts = [p for p in (typing.get_args(hint) if union else (hint,)) if p is not type(None)]
    scalars = [p for p in parts if p in _PRIMITIVES]
    lists = [p for p in parts if p is list or typing.get_origin(p) is list]
    items = [(typing.get_args(p) or (Any,))[0] for p in lists]
    ok = (
        len(scalars) + len(lists) == len(parts)
        and len(scalars) <= 1
        and len(lists) <= 1
        and all(i is Any or i in _PRIMITIVES for i in items)
        and (not scalars or not lists or scalars[0] is str)  # text or a list
    )
    if not ok or not parts:
        raise TypeError(
            f"no check for settings of type {hint}: use bool, int, float, str, a list of one "
            "of them, str | list[...], any of these | None, or Any"
        )
    optional = union and type(None) in typing.get_args(hint)
    return SettingType(scalars[0] if scalars else None, items[0] if items else None, optional)


def _omegaconf_type(kind: SettingType) -> Any:
    """The type OmegaConf holds: the setting's own, or Any where it has none (text or a list)."""
    if kind.group is not None:
        return kind.group
    if kind.anything or (kind.scalar is not None and kind.items is not None):
        return Any  # checked by _normalise
    t = kind.scalar if kind.items is None else list[kind.items]
    return typing.Optional[t] if kind.optional else t  # noqa: UP045 (OmegaConf reads Optional)


def _fields(schema: type) -> dict[str, SettingType]:
    hints = typing.get_type_hints(schema)
    return {
        f.name: _setting_type(f.metadata.get(_DECLARED, hints[f.name]))
        for f in dataclasses.fields(schema)
    }


def setting_types(schema: type, prefix: str = "") -> dict[str, SettingType]:
    """Every setting of ``schema`` by dotted key (groups and leaves), with its type."""
    out: dict[str, SettingType] = {}
    for name, kind in _fields(schema).items():
        out[prefix + name] = kind
        if kind.group is not None:
            out.update(setting_types(kind.group, f"{prefix}{name}."))
    return out


def optional_examples(schema: type) -> dict[str, Any]:
    """The numeric settings that may be null, each with an example of the type they take
    otherwise (``{"optim.grad_clip": 1.0}``): what ``optistate COMMAND --help`` and the tests
    read (:func:`optistate_env.cli.command_settings`)."""
    return {
        k: kind.scalar(1)
        for k, kind in setting_types(schema).items()
        if kind.optional and kind.items is None and kind.scalar in (int, float)
    }


def settings_schema(
    name: str, defaults: Mapping[str, Any], types: Mapping[str, Any] | None = None
) -> type:
    """The structured config of a command's ``defaults``: a dataclass named ``name`` with one
    field per setting (a nested dataclass per group), its default the setting's default and its
    type the default's (``3.0``: float, ``[0, 1]``: list[int]), or ``types[dotted key]`` where
    the default cannot say (``{"out": str | None, "command": str | list[float]}``).

    Raises:
        TypeError: a default that gives no type (``None``, an empty or mixed list) and no entry
            in ``types``, or an entry of ``types`` that is no setting (mistakes in the code).
    """
    types = dict(types or {})
    schema = _schema(name, defaults, types, "")
    stray = sorted(set(types) - set(setting_types(schema)))
    if stray:
        raise TypeError(f"{name}: types of no setting: {stray}")
    return schema


def _schema(name: str, defaults: Mapping[str, Any], types: Mapping[str, Any], prefix: str) -> type:
    fields = []
    for key, value in defaults.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value and dotted not in types:
            group = _schema(f"{name}_{key}", value, types, f"{dotted}.")
            fields.append((key, group, dataclasses.field(default_factory=group)))
            continue
        hint = types[dotted] if dotted in types else _type_of(dotted, value)
        if isinstance(value, tuple):
            value = list(value)
        default: Any = (
            {"default_factory": lambda v=value: copy.deepcopy(v)}
            if getattr(value, "__hash__", None) is None  # a list: each instance its own
            else {"default": value}
        )
        kind = _setting_type(hint)
        field = dataclasses.field(**default, metadata={_DECLARED: hint})
        fields.append((key, _omegaconf_type(kind), field))
    return dataclasses.make_dataclass(name, fields)


def _type_of(key: str, value: Any) -> Any:
    if isinstance(value, _PRIMITIVES):
        return type(value)
    if isinstance(value, (list, tuple)) and value:
        kinds = {type(v) for v in value}
        if len(kinds) == 1 and kinds <= set(_PRIMITIVES):
            return list[kinds.pop()]
    raise TypeError(f"setting {key!r}: its default {value!r} gives no type; name one in types")


def _expected(key: str, kind: SettingType, example: Any = None) -> str:
    null = " (or null)" if kind.optional else ""
    if kind.group is not None:
        names = ", ".join(f"{key}.{f.name}" for f in dataclasses.fields(kind.group))
        return f"a group of settings ({names})"
    if kind.items is not None:
        what = "a list" if kind.items is Any else f"a list of {_PLURAL[kind.items]}"
        if kind.scalar is not None:
            return f"{_WORDS[kind.scalar]} or {what}{null}"
        e = f" (e.g. {','.join(_shown(x) for x in example)})" if isinstance(example, list) else ""
        return f"{what}{null}{e}"
    return f"{_WORDS[kind.scalar]}{null}" if kind.scalar is not None else "anything"


def _shown(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


# -- reading values as the command line writes them --------------------------------------------
class _Refused(ValueError):
    """A value that cannot be of its setting's type (the key and the value ride along)."""

    def __init__(self, key: str, value: Any) -> None:
        super().__init__(key)
        self.key, self.value = key, value


def _scalar(key: str, base: type, value: Any) -> Any:
    if isinstance(value, (Mapping, list, tuple)) or value is None:
        raise _Refused(key, value)
    if base is str:
        return _shown(value) if isinstance(value, (bool, int, float)) else str(value)
    if base is bool:
        if isinstance(value, bool):
            return value
        raise _Refused(key, value)
    if isinstance(value, bool):
        raise _Refused(key, value)
    number = value
    if isinstance(value, str):
        try:
            number = float(value.strip())
        except ValueError:
            raise _Refused(key, value) from None
    if not isinstance(number, (int, float)) or not math.isfinite(number):
        raise _Refused(key, value)
    if base is int:
        if isinstance(number, float) and not number.is_integer():
            raise _Refused(key, value)
        return int(number)
    return float(number)


def _value(key: str, kind: SettingType, value: Any) -> Any:
    if kind.items is not None and (kind.scalar is None or isinstance(value, (list, tuple))):
        items = value
        if isinstance(value, str):
            parts = [s.strip() for s in value.strip().strip("[]").split(",") if s.strip()]
            items = [_yaml_scalar(s) for s in parts]
        elif not isinstance(value, (list, tuple)):
            items = [value]
        if kind.items is Any:
            return list(items)
        try:
            return [_scalar(key, kind.items, x) for x in items]
        except _Refused:
            raise _Refused(key, value) from None
    return _scalar(key, kind.scalar, value)  # type: ignore[arg-type]


def _normalise(schema: type, values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``values`` with the command line's spellings read as their settings' types (keys the
    schema lacks pass through: OmegaConf refuses them)."""
    kinds = _fields(schema)
    out: dict[str, Any] = {}
    for name, value in values.items():
        key, kind = f"{prefix}{name}", kinds.get(str(name))
        if kind is None or kind.anything:
            out[name] = value
        elif value is None:
            if not kind.optional:
                raise _Refused(key, value)
            out[name] = None
        elif kind.group is not None:
            if not isinstance(value, Mapping):
                raise _Refused(key, value)
            out[name] = _normalise(kind.group, value, f"{key}.")
        else:
            out[name] = _value(key, kind, value)
    return out


def _yaml_scalar(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _nest(dotted: Mapping[str, Any]) -> dict[str, Any]:
    """``{"optim.lr": 1e-3}`` -> ``{"optim": {"lr": 1e-3}}``."""
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        *groups, leaf = str(key).split(".")
        node = out
        for g in groups:
            node = node.setdefault(g, {})
            if not isinstance(node, dict):
                raise ValueError(f"setting {key!r}: {g!r} is given a value and a group")
        node[leaf] = value
    return out


def _value_at(values: Any, key: str) -> Any:
    node: Any = values
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    return node


# -- building a command's settings -------------------------------------------------------------
def make_settings(
    schema: type, overrides: Mapping[str, Any], base: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The schema's defaults (or ``base``: complete settings over them), then ``config=FILE``
    (if given), then the other ``key=value`` overrides (dotted keys), merged and validated by
    OmegaConf against ``schema``; returns plain dicts and lists.

    Raises:
        ValueError: one line: an unknown key (with the valid ones), a value of the wrong type
            (``optim.lr: expected a number, got 'abc'``), a missing or malformed config file, a
            setting left without a value (a schema without defaults and an incomplete ``base``).
    """
    overrides = dict(overrides)
    path = overrides.pop("config", None)
    kinds = setting_types(schema)
    for dotted in overrides:  # a dotted key names groups on its way (seed.x: no such setting)
        groups = str(dotted).split(".")[:-1]
        if any(
            kinds.get(".".join(groups[: i + 1]), _LEAF).group is None for i in range(len(groups))
        ):
            raise _unknown("", dotted, kinds)
    layers = [] if base is None else [("", base)]
    if path is not None:
        layers.append((f"config file {str(path)!r}: ", read_config_file(path)))
    layers.append(("", _nest(overrides)))
    cfg = OmegaConf.structured(schema)
    examples = base if base is not None else OmegaConf.to_container(cfg)
    for where, values in layers:
        try:
            cfg = OmegaConf.merge(cfg, _normalise(schema, values))
        except _Refused as e:
            expected = _expected(e.key, kinds[e.key], _value_at(examples, e.key))
            raise ValueError(f"{where}{e.key}: expected {expected}, got {e.value!r}") from None
        except ConfigKeyError as e:
            raise _unknown(where, str(e.full_key), kinds) from None
        except OmegaConfBaseException as e:
            key = str(e.full_key or "").split("[")[0]
            if key not in kinds:
                raise ValueError(f"{where}{' '.join(str(e).split())}") from None
            expected = _expected(key, kinds[key], _value_at(examples, key))
            got = _value_at(values, key)
            raise ValueError(f"{where}{key}: expected {expected}, got {got!r}") from None
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ValueError(f"no value for {missing}: every setting needs one")
    try:
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except OmegaConfBaseException as e:  # an interpolation ${...} that does not resolve
        raise ValueError(f"{e.full_key}: {' '.join(str(e).split())}") from None


_LEAF = SettingType(anything=True)


def _unknown(where: str, key: str, kinds: Mapping[str, SettingType]) -> ValueError:
    valid = sorted(k for k, kind in kinds.items() if kind.group is None and not k.startswith("_"))
    return ValueError(f"{where}unknown setting {key!r}: expected one of {valid}")


def with_config_file(
    defaults: Mapping[str, Any],
    overrides: Mapping[str, Any],
    types: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """:func:`make_settings` over the schema of ``defaults`` (:func:`settings_schema`; ``types``:
    the types the defaults cannot give): the defaults, then ``config=path.yaml`` (if given;
    merged group by group), then the other ``key=value`` overrides, every value typed.

    Raises:
        ValueError: a missing or malformed config file (the message names the file, line and
            problem), an unknown key, a value of the wrong type.
    """
    return make_settings(settings_schema("Settings", defaults, types), overrides)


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
