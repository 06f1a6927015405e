"""Estimators by name: one registry for the env, the evaluations, the trials and the CLI.

>>> from optistate_env import estimators
>>> estimators.available()[:4]
['gru', 'gru_gated', 'inekf', 'linear_kf']
>>> spec = estimators.parse_specs("optistate_kf,linear_kf:baseline")[1]
>>> spec.name, spec.label
('linear_kf', 'baseline')

- :func:`available`: the names, sorted: the built-ins ``truth``, ``optistate_kf``,
  ``linear_kf``, ``inekf``, ``gru``, ``gru_gated`` (the learned ones, :data:`NEEDS_CHECKPOINT`,
  take ``checkpoint=``) and every plugin of the entry-point group
  ``optistate.estimators``;
- :func:`make`: ``make(name, robot, **options)`` → an estimator with ``reset(x0)``,
  ``step(reading, forces_w, contact) -> x̂ (12,)``, ``state``, ``cov`` (12, 12) and
  ``rejections`` (:class:`~optistate_env.estimation.base.Estimator`);
- :class:`EstimatorSpec`: an estimator *instance*: a name, a label (tables, legends and metrics
  keys show it verbatim) and options; :func:`parse_specs` reads them from config files (a list
  of ``{name, label, options}``) and from the command line's short form
  ``name[:label][:key=value]...`` (comma-separated for several, see ``docs/estimators.md``).

An estimator that reads the truth (``truth``) declares ``needs_truth = True``; the loop that
steps it sets its ``truth_source`` (a callable returning the true state (12,)) first: see
:func:`attach_truth`.

A plugin is a factory ``f(robot, **options)`` registered under the entry-point group
``optistate.estimators``; its name is the entry point's. A plugin that fails to load, or whose
factory returns something without ``reset`` and ``step``, is refused when it is made, naming the
plugin and its distribution; the other estimators are unaffected.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from optistate_env.estimation.base import Estimator
from optistate_env.estimators import builtin

__all__ = [
    "BUILTIN",
    "NEEDS_CHECKPOINT",
    "PLUGIN_GROUP",
    "RENAMED",
    "EstimatorSpec",
    "PluginEstimator",
    "attach_truth",
    "available",
    "canonical",
    "check_names",
    "make",
    "parse_specs",
]

log = logging.getLogger(__name__)

PLUGIN_GROUP = "optistate.estimators"


def _gru(robot: Any, **options: Any) -> Any:
    # torch and the checkpoint loader: heavy, imported only when a GRU is made
    from optistate_env.estimators.gru import gru

    return gru(robot, **options)


def _gru_gated(robot: Any, **options: Any) -> Any:
    from optistate_env.estimators.gru import gru_gated

    return gru_gated(robot, **options)


# name -> factory f(robot, **options)
BUILTIN: dict[str, Callable[..., Any]] = {
    "truth": builtin.truth,
    "optistate_kf": builtin.optistate_kf,
    "linear_kf": builtin.linear_kf,
    "inekf": builtin.inekf,
    "gru": _gru,
    "gru_gated": _gru_gated,
}
# The learned estimators: each needs the option checkpoint=PATH.
NEEDS_CHECKPOINT = ("gru", "gru_gated")
# Names of earlier versions -> the one name each estimator has now.
RENAMED = {
    "kf": "optistate_kf",
    "baseline": "linear_kf",
    "baseline_kf": "linear_kf",
    "oracle": "truth",
    "learned": "gru",
    "optistate": "gru",
}


def _plugins() -> dict[str, metadata.EntryPoint]:
    """The entry points of :data:`PLUGIN_GROUP` (not loaded), by name; a plugin named like a
    built-in is ignored with a warning."""
    found: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=PLUGIN_GROUP):
        if ep.name in BUILTIN:
            log.warning(
                "estimator plugin %r (%s) ignored: a built-in estimator has that name",
                ep.name,
                _distribution(ep),
            )
            continue
        found.setdefault(ep.name, ep)
    return found


def _distribution(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "distribution unknown"
    return f"distribution {dist.metadata['Name']} {dist.version}"


def available() -> list[str]:
    """Every estimator name, sorted: the built-ins and the plugins."""
    return sorted({*BUILTIN, *_plugins()})


def _unknown(name: Any) -> ValueError:
    if isinstance(name, str) and name in RENAMED:
        return ValueError(
            f"estimator {name!r} was renamed {RENAMED[name]!r}: expected one of {available()}"
        )
    return ValueError(f"unknown estimator {name!r}: expected one of {available()}")


def canonical(name: str) -> str:
    """The current name of an estimator given by any of its names (:data:`RENAMED`): what
    records written before the renaming (a dataset's ``policy``) are compared by."""
    return RENAMED.get(name, name)


def check_names(names: Iterable[Any]) -> None:
    """Refuse (``ValueError`` listing :func:`available`) any name that is not registered."""
    rest = [n for n in names if not (isinstance(n, str) and n in BUILTIN)]
    if not rest:  # the built-ins need no scan of the installed distributions
        return
    known = set(available())
    for name in rest:
        if not isinstance(name, str) or name not in known:
            raise _unknown(name)


def make(name: str, robot: Any, **options: Any) -> Any:
    """The estimator ``name`` for ``robot`` with its ``options``.

    Raises:
        ValueError: an unknown (or renamed) name; a plugin that fails to load or whose factory
            returns something without ``reset``/``step`` (the message names the plugin and its
            distribution).
    """
    if isinstance(name, str) and name in BUILTIN:
        return BUILTIN[name](robot, **options)
    plugins = _plugins()
    if not isinstance(name, str) or name not in plugins:
        raise _unknown(name)
    ep = plugins[name]
    where = f"estimator plugin {name!r} ({ep.value}, {_distribution(ep)})"
    try:
        factory = ep.load()
    except Exception as e:  # any failure of third-party code: refuse, naming it
        raise ValueError(f"{where} failed to load: {type(e).__name__}: {e}") from e
    try:
        est = factory(robot, **options)
    except Exception as e:  # its own refusal of the options, or a bug: name the plugin
        raise ValueError(f"{where} could not be made: {type(e).__name__}: {e}") from e
    missing = [m for m in ("reset", "step") if not callable(getattr(est, m, None))]
    if missing:
        raise ValueError(
            f"{where} returned a {type(est).__name__} without {' and '.join(missing)}: "
            "expected an estimator with reset(x0) and step(reading, forces_w, contact)"
        )
    return est if isinstance(est, Estimator) else PluginEstimator(est, name)


class PluginEstimator(Estimator):
    """A plugin's estimator that is not an :class:`Estimator` subclass, given the base's
    interface: ``state`` (its own, else the last step's result), ``cov`` (its own, else the
    identity), ``rejections`` (its own, else none) and ``rejected_total``; every other attribute
    is the plugin object's (:attr:`inner`)."""

    def __init__(self, inner: Any, name: str) -> None:
        self.__dict__["inner"] = inner
        super().__init__()
        self.name = name

    def __getattr__(self, attr: str) -> Any:  # only for what the adapter does not define
        return getattr(self.__dict__["inner"], attr)

    @property
    def rejections(self) -> dict[str, int]:
        r = getattr(self.inner, "rejections", None)
        return r if isinstance(r, dict) else {}

    @rejections.setter
    def rejections(self, value: dict[str, int]) -> None:
        pass  # the plugin keeps its own counters

    def _sync(self, x: Any = None) -> np.ndarray:
        state = getattr(self.inner, "state", None)
        self.state = np.array(x if state is None else state, dtype=float)
        cov = getattr(self.inner, "cov", None)
        if cov is not None:
            self.cov = np.array(cov, dtype=float)
        return self.state

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.inner.reset(x0)
        self._sync(np.zeros(12) if x0 is None else x0)

    def step(self, reading: Any, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        return self._sync(self.inner.step(reading, forces_w, contact))


def attach_truth(estimator: Any, source: Callable[[], np.ndarray]) -> None:
    """Hand ``source`` (``() -> (12,)`` true state of the tick being estimated) to an estimator
    that declares ``needs_truth``; a no-op for the others."""
    if getattr(estimator, "needs_truth", False):
        target = estimator.inner if isinstance(estimator, PluginEstimator) else estimator
        target.truth_source = source


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator instance: registry ``name``, ``label`` (default: the name) and ``options``
    (keyword arguments of the factory)."""

    name: str
    label: str = ""
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_names([self.name])
        if not isinstance(self.label, str):
            raise ValueError(f"estimator label: expected a string, got {self.label!r}")
        if not self.label:
            object.__setattr__(self, "label", self.name)
        if not isinstance(self.options, dict):
            raise ValueError(f"estimator {self.label!r} options: expected a mapping")

    def make(self, robot: Any) -> Any:
        """The estimator of this instance (:func:`make`)."""
        return make(self.name, robot, **self.options)

    def short(self) -> str:
        """This instance in the command line's short form."""
        parts = [self.name] + ([self.label] if self.label != self.name else [])
        return ":".join(parts + [f"{k}={v}" for k, v in self.options.items()])


def _value(text: str) -> Any:
    """A short-form option value: an int, a float, true/false/none, else the string."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _parse_short(item: str) -> EstimatorSpec:
    name, *rest = item.strip().split(":")
    label, options = "", {}
    for i, part in enumerate(rest):
        key, eq, val = part.partition("=")
        if eq:
            if not key:
                raise ValueError(f"estimator {item!r}: expected key=value, got {part!r}")
            options[key] = _value(val)
        elif i == 0:
            label = part
        else:
            raise ValueError(
                f"estimator {item!r}: expected name[:label][:key=value]..., got {part!r} after "
                "the options"
            )
    return EstimatorSpec(name, label, options)


def parse_specs(value: Any) -> list[EstimatorSpec]:
    """Estimator instances from a config value: a short-form string
    (``"optistate_kf,gru:full:checkpoint=runs/full.pt"``), or a list whose items are short-form
    strings, mappings ``{name, label, options}`` or :class:`EstimatorSpec`. Labels must be
    distinct (``ValueError`` otherwise)."""
    if value is None:
        return []
    items = [s for s in value.split(",") if s.strip()] if isinstance(value, str) else list(value)
    specs = []
    for item in items:
        if isinstance(item, EstimatorSpec):
            specs.append(item)
        elif isinstance(item, str):
            specs.append(_parse_short(item))
        elif isinstance(item, dict):
            extra = sorted(set(item) - {"name", "label", "options"})
            if extra or "name" not in item:
                raise ValueError(
                    f"estimator {item!r}: expected keys name, label (optional), options "
                    f"(optional), got {sorted(item)}"
                )
            specs.append(
                EstimatorSpec(
                    item["name"], item.get("label") or "", dict(item.get("options") or {})
                )
            )
        else:
            raise ValueError(
                f"estimator: expected a name, a mapping or an EstimatorSpec, got {item!r}"
            )
    labels = [s.label for s in specs]
    dup = sorted({lb for lb in labels if labels.count(lb) > 1})
    if dup:
        raise ValueError(
            f"estimator labels must be distinct, got {dup} more than once (name:label)"
        )
    return specs
