"""The leaderboard: every estimator on a fixed, versioned scenario suite, open and closed loop.

**The suite** is a folder (``configs/leaderboard/``): ``suite.yaml`` gives its ``version``, its
``name``, the ``robot`` and the scenarios in table order, one file ``<name>.yaml`` each
(:class:`ScenarioSchema`: ``terrain``, ``seeds``, ``duration``, ``commands``, ``disturbances``,
``faults``, ``description``). Both are read by OmegaConf against structured configs
(:func:`optistate_env.overrides.make_settings`): an unknown key, a value of the wrong type, a
missing one, a negative duration or a disturbance that cannot happen (out of its range, or
after the scenario ends) is a ``ValueError`` naming the file and the key. ``disturbances`` and
``faults`` are the env's options of the same names
(:class:`~optistate_env.sim.disturbances.Disturbances`, :class:`~optistate_env.sim.disturbances.
Faults`), passed to it as they are.

**A log scenario** (:class:`LogScenarioSchema`: ``log``, optional ``duration``,
``description``) replays an imported robot log (``optistate import``, :mod:`optistate_env.logs`;
a relative path is from the scenario file's folder) in place of a simulated recording: open loop
only, every estimator replaying the log from its first true state and scored by the same
metrics; the closed loop is impossible on a log (nothing to feed the estimate back into), so its
table says it was skipped. A log without ground truth is refused as a scenario (nothing to
score against), and so is a log imported for another robot than the suite's, when it runs.

**Each estimator instance** runs on every scenario and seed twice:

- *open loop*: on the same recorded inputs, the trial recorded with the truth fed to the MPC
  (:func:`~optistate_env.study.trial.run_trial` with ``feedback="truth", record=True``), so
  every estimator sees the same motion; replayed from the true first state
  (:func:`~optistate_env.estimation.recording.replay`) and scored by
  :func:`~optistate_env.metrics.trajectory_metrics` (ATE unaligned, the ranking measure; ATE
  SE(3)-aligned; RPE over 1 m and 5 m; drift % horizontal and vertical; per-component RMSE);
- *closed loop*: its estimate feeding the MPC (``run_trial(..., feedback="action")``): falls and
  their causes, left the terrain (never a fall), velocity-tracking RMSE, estimation RMSE.

``truth`` is the open loop's reference, so it is not replayed; its closed-loop row (the
reference row) is the recording's own trial, the MPC fed with the true state. An estimator that
raises, or returns non-finite values, in a scenario is a *failure* of that estimator there, with
the reason, ranked below the others; never a crash of the leaderboard.

**The cache** (``cache/`` in the output folder unless told otherwise): the recorded inputs by
suite version + scenario settings + robot + seed, and every result by the same + the estimator's
name and options (not its label), so a second run with one more estimator runs only that one.
**Versions**: ``leaderboard.json`` records the suite's version and every setting; an output
folder holding results of another version is refused (:func:`check_comparable`), and so are two
result files of different versions (:func:`load_results`).

Work is fanned out (:func:`optistate_env.data.fanout.fan_out`) to ``workers`` processes
(``engine="local"``: ``concurrent.futures`` with the spawn context, or this process alone for
one worker) or Ray tasks (``engine="ray"``, ``address``; a task whose worker was lost runs
again): one job per scenario × seed for the recording and the open loop, one per scenario ×
seed × estimator for the closed loop, the longest first, with a progress bar. Each job writes
its results into the cache as it finishes, so an interrupted run resumes with the jobs it had
not finished.

>>> from optistate_env.study.leaderboard import load_suite, run_leaderboard
>>> suite = load_suite().select(scenarios=["flat"], seeds=[0], duration=10.0)
>>> doc = run_leaderboard(suite, "linear_kf,inekf", out="runs/leaderboard_tiny")
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
import time
from collections.abc import Iterable, Sequence
from contextlib import closing
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import MISSING

from optistate_env import estimators
from optistate_env.data.fanout import check_engine, fan_out
from optistate_env.estimation.recording import RECORDING_COLUMNS, Recording, replay
from optistate_env.estimators import EstimatorSpec, attach_truth, parse_specs
from optistate_env.metrics import trajectory_metrics
from optistate_env.overrides import check_range, make_settings
from optistate_env.robots.robot import load_robot
from optistate_env.sim.commands import CommandConfig
from optistate_env.sim.disturbances import Disturbances, Faults
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.leaderboard_report import leaderboard_doc, write_json, write_leaderboard
from optistate_env.study.trial import run_trial

__all__ = [
    "SUITE_DIR",
    "CommandSchema",
    "LogScenarioSchema",
    "Scenario",
    "ScenarioSchema",
    "Suite",
    "SuiteSchema",
    "check_comparable",
    "code_version",
    "digest",
    "learned_from_study",
    "load_results",
    "load_scenario",
    "load_suite",
    "resolve_estimators",
    "run_leaderboard",
]

log = logging.getLogger(__name__)

# the suite of this checkout: configs/leaderboard/ at the repository root, beside the package
SUITE_DIR = Path(__file__).resolve().parents[2] / "configs" / "leaderboard"
RESULTS_SCHEMA = 2  # the layout of leaderboard.json and of the cached results
TRACE_EVERY = 20  # ticks between the samples kept for the plots (10 Hz at 200 Hz)


# -- the suite's files -------------------------------------------------------------------------
@dataclass
class CommandSchema:
    """A scenario's ``commands``: the fields of :class:`~optistate_env.sim.commands.
    CommandConfig` (mode ``random``, ``straight`` or ``fixed``)."""

    mode: str = "random"
    vx_range: list[float] = field(default_factory=lambda: [-0.3, 0.8])
    vy_max: float = 0.3
    yaw_rate_max: float = 0.5
    hold_range: list[float] = field(default_factory=lambda: [2.0, 5.0])
    straight_speed: float = 0.5
    fixed: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    start_delay: float = 0.5


@dataclass
class ScenarioSchema:
    """One scenario file. ``disturbances`` and ``faults``: the env's options of those names
    (fields of :class:`~optistate_env.sim.disturbances.Disturbances` and
    :class:`~optistate_env.sim.disturbances.Faults`; empty: none)."""

    terrain: str = MISSING
    seeds: list[int] = MISSING
    duration: float = MISSING  # s of simulated time per seed
    commands: CommandSchema = field(default_factory=CommandSchema)
    disturbances: Any = field(default_factory=dict)
    faults: Any = field(default_factory=dict)
    description: str = ""


@dataclass
class LogScenarioSchema:
    """A log scenario's file (a file with a ``log`` key): the imported-log folder, the seconds
    of it replayed (None: all), the description."""

    log: str = MISSING
    duration: float | None = None
    description: str = ""


@dataclass
class SuiteSchema:
    """``suite.yaml``: the version (text), the name, the robot (None: built-in), the scenario
    names in table order (``<name>.yaml`` beside it)."""

    version: str = MISSING
    scenarios: list[str] = MISSING
    name: str = "optistate-leaderboard"
    robot: str | None = None


@dataclass(frozen=True)
class Scenario:
    """A checked scenario. :meth:`settings` is what its runs depend on (everything but the
    name, the seeds and the description)."""

    name: str
    terrain: str
    seeds: tuple[int, ...]
    duration: float
    commands: dict[str, Any]
    disturbances: dict[str, Any]
    faults: dict[str, Any]
    description: str = ""
    log: str | None = None  # an imported-log folder: a log scenario (module docstring)
    log_id: str = ""  # the digest of its meta.json, for the cache keys

    def settings(self) -> dict[str, Any]:
        if self.log is not None:
            return {"log": self.log, "log_id": self.log_id, "duration": self.duration}
        return {
            "terrain": self.terrain,
            "duration": self.duration,
            "commands": self.commands,
            "disturbances": self.disturbances,
            "faults": self.faults,
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "seeds": list(self.seeds),
            **self.settings(),
            "description": self.description,
        }

    def command_config(self) -> CommandConfig:
        c = self.commands
        return CommandConfig(
            **{
                **c,
                "vx_range": tuple(c["vx_range"]),
                "hold_range": tuple(c["hold_range"]),
                "fixed": tuple(c["fixed"]),
            }
        )

    def scheduled(self) -> list[tuple[str, float]]:
        """(``section.field``, start time s) of every disturbance and fault it schedules."""
        out = []
        for key, kind in (("disturbances", Disturbances), ("faults", Faults)):
            out += [(f"{key}.{k}", at) for k, at in _scheduled(kind.from_value(getattr(self, key)))]
        return out

    def env_options(self) -> dict[str, Any]:
        """The env keywords of its disturbances and faults (empty ones left out)."""
        opts = {"disturbances": self.disturbances, "faults": self.faults}
        return {k: v for k, v in opts.items() if v}


@dataclass(frozen=True)
class Suite:
    """A checked suite: its version, name, robot (None: built-in), folder and scenarios."""

    version: str
    name: str
    scenarios: tuple[Scenario, ...]
    robot: str | None = None
    path: str = ""
    selection: dict[str, Any] = field(default_factory=dict)  # what select() changed

    def scenario(self, name: str) -> Scenario:
        for s in self.scenarios:
            if s.name == name:
                return s
        raise ValueError(f"unknown scenario {name!r}: expected one of {self.names}")

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.scenarios]

    def select(
        self,
        scenarios: Iterable[str] | str | None = None,
        seeds: Iterable[int] | None = None,
        duration: float | None = None,
    ) -> Suite:
        """A quick run's subset: only ``scenarios`` (names; None: all), every scenario with
        ``seeds`` (None: its own), each at most ``duration`` s long (None: its own). The
        selection is recorded with the results; the cache keys hold the changed settings.

        Raises:
            ValueError: an unknown scenario name, no seed, a seed < 0, a non-positive duration.
        """
        chosen = list(self.scenarios)
        sel: dict[str, Any] = dict(self.selection)
        if scenarios is not None:
            names = (
                [s for s in scenarios.split(",") if s]
                if isinstance(scenarios, str)
                else list(scenarios)
            )
            chosen = [self.scenario(n) for n in names]
            sel["scenarios"] = names
        if seeds is not None:
            seeds = _check_seeds("seeds", seeds)
            chosen = [s if s.log else replace(s, seeds=seeds) for s in chosen]  # a log: one run
            sel["seeds"] = list(seeds)
        if duration is not None:
            check_range("duration", duration, above=0.0, at_most=3600.0)
            chosen = [replace(s, duration=min(s.duration, float(duration))) for s in chosen]
            sel["duration"] = float(duration)
            for s in chosen:
                late = [k for k, at in s.scheduled() if at >= s.duration]
                if late:
                    log.warning("scenario %s cut to %g s: %s never happen", s.name, s.duration,
                                ", ".join(late))  # fmt: skip
        return replace(self, scenarios=tuple(chosen), selection=sel)

    def as_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "name": self.name,
            "robot": self.robot,
            "path": self.path,
            "selection": self.selection,
            "scenarios": {s.name: s.as_dict() for s in self.scenarios},
        }


def _check_seeds(key: str, seeds: Iterable[Any]) -> tuple[int, ...]:
    out = tuple(seeds)
    if not out:
        raise ValueError(f"{key}: expected at least one seed, got []")
    for s in out:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"{key}: expected integers ≥ 0, got {list(out)}")
    if len(set(out)) != len(out):
        raise ValueError(f"{key}: expected distinct seeds, got {list(out)}")
    return out


def _suite_dir(path: str | Path | None) -> Path:
    """The suite folder: ``path`` as given where it exists, else (a relative path) under the
    repository root of this checkout (``configs/leaderboard`` from any working directory)."""
    if path is None:
        return SUITE_DIR
    p = Path(str(path))
    if not p.exists() and not p.is_absolute() and (SUITE_DIR.parents[1] / p).exists():
        p = SUITE_DIR.parents[1] / p
    if p.is_file():
        p = p.parent
    if not (p / "suite.yaml").is_file():
        raise ValueError(f"suite: expected a folder with suite.yaml, got {str(path)!r}")
    return p


def load_scenario(path: str | Path, name: str | None = None) -> Scenario:
    """One scenario file, checked (see the module docstring).

    Raises:
        ValueError: naming the file and the key: an unknown key, a wrong type, a missing key,
            a duration ≤ 0, an unknown terrain, a bad command range, a disturbance or fault out
            of its range or scheduled after the scenario's end.
    """
    p = Path(str(path))
    name = name or p.stem
    where = f"scenario {name!r} ({p})"
    doc = _yaml_mapping(p)
    if "log" in doc:
        return _load_log_scenario(p, name, where)
    try:
        cfg = make_settings(ScenarioSchema, {"config": str(p)})
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None

    def fail(key: str, what: str) -> ValueError:
        return ValueError(f"{where}: {key}: {what}")

    try:
        duration = float(check_range("duration", cfg["duration"], above=0.0, at_most=3600.0))
        seeds = _check_seeds("seeds", cfg["seeds"])
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    try:
        (terrain,) = terrain_list([cfg["terrain"]])
    except ValueError as exc:
        raise fail("terrain", str(exc)) from None
    commands = dict(cfg["commands"])
    for key, n in (("vx_range", 2), ("hold_range", 2), ("fixed", 3)):
        if len(commands[key]) != n:
            raise fail(f"commands.{key}", f"expected {n} numbers, got {commands[key]}")
    try:
        CommandConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in commands.items()})
    except ValueError as exc:
        raise fail("commands", str(exc)) from None
    sections = {}
    for key, kind in (("disturbances", Disturbances), ("faults", Faults)):
        value = cfg[key] if cfg[key] is not None else {}
        if not isinstance(value, dict):
            raise fail(key, f"expected a mapping of {kind.__name__} fields, got {value!r}")
        try:
            checked = kind.from_value(value)
        except (ValueError, TypeError) as exc:
            raise fail(key, str(exc)) from None
        for field_name, at in _scheduled(checked):
            if at >= duration:
                raise fail(
                    f"{key}.{field_name}",
                    f"starts at {at:g} s, not before the scenario's end (duration {duration:g} s)",
                )
        sections[key] = value
    return Scenario(
        name,
        terrain,
        seeds,
        duration,
        commands,
        sections["disturbances"],
        sections["faults"],
        str(cfg["description"]),
    )


def _yaml_mapping(p: Path) -> dict[str, Any]:
    """The file's top-level mapping (empty where it is not one: the schema says what is wrong)."""
    import yaml

    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _load_log_scenario(p: Path, name: str, where: str) -> Scenario:
    from optistate_env.logs import open_log

    try:
        cfg = make_settings(LogScenarioSchema, {"config": str(p)})
    except ValueError as exc:
        raise ValueError(f"{where} (a log scenario): {exc}") from None
    folder = Path(cfg["log"]).expanduser()
    folder = folder if folder.is_absolute() else (p.parent / folder)
    try:
        log_ = open_log(folder.resolve())
    except ValueError as exc:
        raise ValueError(f"{where}: log: {exc}") from None
    if not log_.has_truth:
        raise ValueError(f"{where}: log: {folder} has no ground truth "
                         f"({log_.meta['lacks']['ground_truth']}): a scenario scores the "
                         "estimators against the truth; evaluate it with optistate evaluate "
                         "dataset=LOG instead")  # fmt: skip
    length = float(log_.columns["time"][-1]) if len(log_) else 0.0
    duration = length if cfg["duration"] is None else float(cfg["duration"])
    try:
        check_range("duration", duration, above=0.0, at_most=length)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc} (the log's length)") from None
    log_id = hashlib.sha256((folder / "meta.json").read_bytes()).hexdigest()[:20]
    return Scenario(name, "log", (0,), duration, {}, {}, {}, str(cfg["description"]),
                    log=str(folder.resolve()), log_id=log_id)  # fmt: skip


def _scheduled(settings: Disturbances | Faults) -> list[tuple[str, float]]:
    """(field, start time) of what a disturbance or fault schedules."""
    out: list[tuple[str, float]] = []
    if isinstance(settings, Disturbances):
        if settings.push_every is not None:
            out.append(("push_start", settings.push_start + settings.push_every[0]))
        out += [("pushes", p[0]) for p in settings.pushes]
        if settings.slip_at is not None:
            out.append(("slip_at", settings.slip_at[0]))
        return out
    for name in ("imu_bias_at", "encoder_dead_at", "nan_at"):
        if getattr(settings, name) is not None:
            out.append((name, getattr(settings, name)))
    return out


def load_suite(path: str | Path | None = None) -> Suite:
    """The suite in folder ``path`` (None: ``configs/leaderboard`` of this checkout; a relative
    path that does not exist from here is looked up under the repository root).

    Raises:
        ValueError: a missing folder or file, a malformed one (naming the file and the key), a
            scenario listed twice.
    """
    folder = _suite_dir(path)
    try:
        cfg = make_settings(SuiteSchema, {"config": str(folder / "suite.yaml")})
    except ValueError as exc:
        raise ValueError(f"suite: {exc}") from None
    names = list(cfg["scenarios"])
    if not names:
        raise ValueError(f"suite {folder / 'suite.yaml'}: scenarios: expected at least one")
    if len(set(names)) != len(names):
        raise ValueError(f"suite {folder / 'suite.yaml'}: scenarios: listed twice in {names}")
    scenarios = []
    for n in names:
        f = folder / f"{n}.yaml"
        if not f.is_file():
            raise ValueError(f"suite {folder / 'suite.yaml'}: scenarios: no file {f} for {n!r}")
        scenarios.append(load_scenario(f, n))
    return Suite(str(cfg["version"]), str(cfg["name"]), tuple(scenarios), cfg["robot"], str(folder))


# -- estimators --------------------------------------------------------------------------------
def _check_labels(specs: list[EstimatorSpec]) -> None:
    labels = [s.label for s in specs]
    twice = sorted({lb for lb in labels if labels.count(lb) > 1})
    if twice:
        raise ValueError(f"estimators: the labels {twice} are given twice; label each instance")


def learned_from_study(
    study: str | Path, value: Any = "all", checkpoint: str | None = None
) -> list[EstimatorSpec]:
    """:func:`resolve_estimators` of ``value``, then the learned models of the study folder
    ``study`` (:func:`~optistate_env.study.reproduce.study_models`) as ``gru`` instances under
    their study labels (``gru_no_vision``, ``gru_dagger``, ...), with the study's
    ``position_tau``. A model that reads depth
    latents is left out with a logged reason: the suite's recordings carry no depth frames.

    Raises:
        ValueError: not a finished study folder; a study label that ``value`` already uses.
    """
    from optistate_env.study.reproduce import study_models  # the study's folder layout

    specs = resolve_estimators(value, checkpoint)
    for label, m in study_models(study).items():
        if m["vision"]:
            log.warning("leaderboard study=%s: %s (%s) reads depth latents, which the suite's "
                        "recordings do not carry: skipped", study, label, m["variant"])  # fmt: skip
            continue
        options = {"checkpoint": m["checkpoint"]}
        if m["position_tau"]:  # as the study scored it
            options["position_tau"] = m["position_tau"]
        specs.append(EstimatorSpec("gru", label, options))
    _check_labels(specs)
    return specs


def resolve_estimators(value: Any = "all", checkpoint: str | None = None) -> list[EstimatorSpec]:
    """The estimator instances of ``value``: ``"all"`` (every registered estimator, plugins
    included; ``gru`` only with a ``checkpoint``), or what :func:`~optistate_env.estimators.
    parse_specs` reads (``"linear_kf,inekf"``, a list). A ``gru`` instance without its own
    checkpoint gets ``checkpoint``.

    Raises:
        ValueError: an unknown name (listing the registry), a label given twice, a ``gru``
            without a checkpoint.
    """
    if value == "all" or value == ["all"]:
        learned = estimators.NEEDS_CHECKPOINT
        names = [n for n in estimators.available() if n not in learned or checkpoint]
        specs = parse_specs(names)
    else:
        specs = parse_specs(value)
    out = []
    for s in specs:
        if s.name in estimators.NEEDS_CHECKPOINT and not s.options.get("checkpoint"):
            if not checkpoint:
                raise ValueError(f"estimator {s.label!r} ({s.name}): expected checkpoint=PATH")
            s = EstimatorSpec(s.name, s.label, {**s.options, "checkpoint": checkpoint})
        out.append(s)
    _check_labels(out)
    if not out:
        raise ValueError("estimators: expected at least one")
    return out


# -- cache keys --------------------------------------------------------------------------------
def code_version() -> str:
    """The code that ran: the git commit of this checkout (``+dirty`` with uncommitted changes
    under ``optistate_env/``), else the installed package's version. Recorded with every
    result, not part of the cache keys: a cached result made by other code is reported
    (``run.cached_code``, a warning), and ``fresh=true`` runs it again."""
    root = SUITE_DIR.parents[1]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "optistate_env"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        from importlib import metadata

        try:
            return f"optistate-env {metadata.version('optistate-env')}"
        except metadata.PackageNotFoundError:
            return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def digest(obj: Any) -> str:
    """A cache key: 20 hex digits of the SHA-256 of ``obj`` as JSON (keys sorted)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def recording_key(version: str, robot: str | None, scenario: Scenario, seed: int) -> str:
    """The recorded inputs' key: suite version, robot, the scenario's settings, the seed."""
    return digest(
        {
            "version": version,
            "robot": robot,
            "settings": scenario.settings(),
            "seed": int(seed),
            "schema": RESULTS_SCHEMA,
        }
    )


def result_key(rec_key: str, mode: str, spec: EstimatorSpec) -> str:
    """One result's key: the recording's, the mode, the estimator's name and options."""
    return digest({"recording": rec_key, "mode": mode, "name": spec.name, "options": spec.options})


def _save_recording(path: Path, rec: Recording) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        meta=np.array(json.dumps(rec.meta, default=str)),
        **{k: rec.columns[k] for k in RECORDING_COLUMNS},
    )
    tmp.replace(path)


def _load_recording(path: Path) -> Recording:
    with np.load(path) as z:
        cols = {k: z[k] for k in RECORDING_COLUMNS}
        meta = json.loads(str(z["meta"]))
    return Recording(cols, meta)


# -- the jobs (run in worker processes) --------------------------------------------------------
@dataclass(frozen=True)
class _Job:
    kind: str  # "open" (record, then replay each spec) or "closed" (one spec feeding the MPC)
    scenario: Scenario
    seed: int
    specs: tuple[EstimatorSpec, ...]  # "open": truth's closed-loop row is the recording's
    version: str
    robot: str | None
    cache: str
    fresh: bool = False  # record again even where the cache holds the recording
    code: str = ""  # code_version() of the run, recorded with each result

    @property
    def cost(self) -> float:
        """Simulated seconds it runs, for ordering (a replay and its metrics: a fifth of a
        trial)."""
        if self.kind == "closed":
            return self.scenario.duration
        return self.scenario.duration * (1.0 + 0.2 * len(self.specs))


class _Counted:
    """An estimator that counts its steps, to say at which tick it raised."""

    def __init__(self, est: Any) -> None:
        self.est, self.ticks = est, 0

    def reset(self, x0: Any = None) -> None:
        self.est.reset(x0)

    def step(self, *args: Any) -> np.ndarray:
        self.ticks += 1
        return self.est.step(*args)


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]


def _open_one(rec: Recording, spec: EstimatorSpec, robot: Any) -> tuple[dict, dict | None]:
    """(result, trace) of one estimator replaying ``rec``; a failure names its reason."""
    t = rec["time"]
    base = {"estimator": spec.label, "name": spec.name, "options": spec.options}
    counted = None
    try:
        est = spec.make(robot)
        attach_truth(est, iter(rec["true_state"]).__next__)
        counted = _Counted(est)
        x = replay(rec, counted)
    except Exception as exc:  # any failure of an estimator's code is its failure, not ours
        if counted is None:
            when = " when made"
        else:
            k = max(counted.ticks - 1, 0)
            when = f" at t = {t[k]:.2f} s (tick {k})"
        return {**base, "status": "failed", "reason": f"raised {_error(exc)}{when}"}, None
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        return {
            **base,
            "status": "failed",
            "reason": f"non-finite estimate from t = {t[k]:.2f} s (tick {k}; "
            f"{int(bad.sum())} of {len(x)} ticks)",
        }, None
    m = trajectory_metrics(x, rec["true_state"], t)
    truth = rec["true_state"]
    idx = np.arange(0, len(t), TRACE_EVERY)
    step = np.r_[0.0, np.linalg.norm(np.diff(truth[:, 3:5], axis=0), axis=1)]
    trace = {
        "time": t[idx],
        "distance_h": np.cumsum(step)[idx],
        "est_r": x[idx, 3:6],
        "true_r": truth[idx, 3:6],
    }
    return {**base, "status": "ok", "metrics": m.as_dict()}, trace


def _record(job: _Job) -> tuple[Recording, bool]:
    """(the scenario's truth-fed recording, whether it came from the cache)."""
    key = recording_key(job.version, job.robot, job.scenario, job.seed)
    path = Path(job.cache) / "recordings" / f"{key}.npz"
    if path.is_file() and not job.fresh:
        return _load_recording(path), True
    s = job.scenario
    if s.log is not None:
        return _log_recording(job), True
    row = run_trial(
        "truth",  # the env's own estimator: the truth (the inputs do not depend on it)
        s.terrain,
        job.seed,
        s.duration,
        command=s.command_config(),
        feedback="truth",
        robot=job.robot,
        record=True,
        env_options=s.env_options(),
    )
    rec = row.pop("recording")
    rec.meta.update({"scenario": s.name, "trial": row, "key": key, "code": job.code})
    _save_recording(path, rec)
    return rec, False


def _log_recording(job: _Job) -> Recording:
    """A log scenario's recording: the imported log's first ``duration`` seconds.

    Raises:
        ValueError: the log was imported for another robot than the suite's."""
    from optistate_env.logs import open_log

    s = job.scenario
    log_ = open_log(s.log)
    robot = load_robot(job.robot)
    if list(log_.meta.get("joint_names", [])) != list(robot.joint_names):
        raise ValueError(f"the log {s.log} was imported for the robot {log_.meta.get('robot')} "
                         f"(joints {log_.meta.get('joint_names')}), the suite's is "
                         f"{robot.source} (joints {list(robot.joint_names)})")  # fmt: skip
    rec = log_.recording(seconds=s.duration)
    rec.meta.update({"scenario": s.name, "trial": {}, "code": job.code})
    return rec


def _run_open(job: _Job) -> list[dict[str, Any]]:
    """The recording (from the cache, or run), then every spec replaying it; ``truth``'s
    closed-loop row is the recording's own trial (the truth fed to the MPC)."""
    rkey = recording_key(job.version, job.robot, job.scenario, job.seed)
    where = {"scenario": job.scenario.name, "seed": job.seed}
    try:
        rec, cached = _record(job)
    except Exception as exc:  # the truth-fed run (or the log) failed: no estimator can be scored
        what = "the log" if job.scenario.log else "the recording (truth fed to the MPC)"
        reason = f"{what} raised {_error(exc)}"
        log.warning("leaderboard %s seed %d: %s", job.scenario.name, job.seed, reason)
        return [
            {
                **where,
                "mode": "closed" if s.name == "truth" else "open",
                "estimator": s.label,
                "name": s.name,
                "options": s.options,
                "status": "failed",
                "reason": reason,
            }
            for s in job.specs
        ]
    trial = rec.meta.get("trial", {})
    out = []
    truth = [s for s in job.specs if s.name == "truth"]
    for spec in truth if job.scenario.log is None else []:  # a log: no closed loop
        res = {**where, "mode": "closed", "estimator": spec.label, "name": spec.name,
               "options": spec.options, "status": "ok", "trial": trial,
               "from_recording": True, "code": rec.meta.get("code", "")}  # fmt: skip
        write_json(Path(job.cache) / "results" / f"{result_key(rkey, 'closed', spec)}.json", res)
        out.append(res)
    robot = load_robot(job.robot)
    where["mode"] = "open"
    for spec in job.specs:
        if spec.name == "truth":
            continue
        t0 = time.perf_counter()
        res, trace = _open_one(rec, spec, robot)
        res |= where | {
            "recording_fell": bool(trial.get("fell", False)),
            "recording_left_terrain": bool(trial.get("left_terrain", False)),
            "recording_seconds": float(rec["time"][-1]),
            "wall_seconds": time.perf_counter() - t0,
            "recorded": not cached,
            "code": job.code,
            "recording_code": rec.meta.get("code", ""),
        }
        key = result_key(rkey, "open", spec)
        if trace is not None:
            res["trace"] = f"{key}.npz"
            (Path(job.cache) / "traces").mkdir(parents=True, exist_ok=True)
            np.savez_compressed(Path(job.cache) / "traces" / f"{key}.npz", **trace)
        write_json(Path(job.cache) / "results" / f"{key}.json", res)
        out.append(res)
    return out


def _run_closed(job: _Job) -> list[dict[str, Any]]:
    (spec,) = job.specs
    s = job.scenario
    rkey = recording_key(job.version, job.robot, s, job.seed)
    res: dict[str, Any] = {
        "scenario": s.name,
        "seed": job.seed,
        "mode": "closed",
        "estimator": spec.label,
        "name": spec.name,
        "options": spec.options,
        "code": job.code,
    }
    try:
        row = run_trial(
            spec,
            s.terrain,
            job.seed,
            s.duration,
            command=s.command_config(),
            feedback="action",
            robot=job.robot,
            env_options=s.env_options(),
        )
    except Exception as exc:  # an estimator that raises: its failure in this scenario
        res |= {"status": "failed", "reason": f"raised {_error(exc)}"}
    else:
        res |= {"status": "ok", "trial": row}
        if row["substituted_ticks"]:
            res |= {
                "status": "failed",
                "reason": f"{row['substituted_ticks']} ticks of non-finite (or out of range) "
                "estimates, replaced by the env",
            }
    write_json(Path(job.cache) / "results" / f"{result_key(rkey, 'closed', spec)}.json", res)
    return [res]


def _run_job(job: _Job) -> list[dict[str, Any]]:
    return _run_open(job) if job.kind == "open" else _run_closed(job)


# -- the run -----------------------------------------------------------------------------------
def load_results(path: str | Path, version: str | None = None) -> dict[str, Any]:
    """A ``leaderboard.json`` (or its folder); with ``version``, refused unless it is of that
    suite version.

    Raises:
        ValueError: no such file, not a leaderboard, another suite version.
    """
    p = Path(str(path))
    p = p / "leaderboard.json" if p.is_dir() else p
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"leaderboard results {str(p)!r}: {exc}") from None
    if not isinstance(doc, dict) or "suite" not in doc:
        raise ValueError(f"leaderboard results {str(p)!r}: not a leaderboard.json")
    if version is not None:
        check_comparable(doc, version, str(p))
    return doc


def check_comparable(doc: dict[str, Any], version: str, where: str = "results") -> None:
    """Refuse results of a suite version other than ``version``.

    Raises:
        ValueError: naming both versions.
    """
    theirs = str(doc.get("suite", {}).get("version"))
    if theirs != str(version):
        raise ValueError(
            f"{where}: results of suite version {theirs!r}, this suite is version "
            f"{str(version)!r}; results of different versions are not compared (use another "
            "out= folder)"
        )


def _cached(cache: Path, rec_key: str, mode: str, spec: EstimatorSpec) -> dict | None:
    p = cache / "results" / f"{result_key(rec_key, mode, spec)}.json"
    if not p.is_file():
        return None
    try:
        res = json.loads(p.read_text())
    except ValueError:
        return None
    return {**res, "estimator": spec.label}  # the label is not part of the key


def _jobs(
    suite: Suite, specs: Sequence[EstimatorSpec], cache: Path, fresh: bool, code: str = ""
) -> tuple[list[_Job], list[dict[str, Any]]]:
    """(the jobs to run, the results found in the cache)."""
    jobs, found = [], []
    for sc in suite.scenarios:
        for seed in sc.seeds:
            rk = recording_key(suite.version, suite.robot, sc, seed)
            todo, closed = [], []
            for spec in specs:
                if sc.log is not None and spec.name == "truth":
                    continue  # a log: no closed loop, so no reference row
                # truth: no open loop (it is the reference); its closed loop is the recording's
                mode = "closed" if spec.name == "truth" else "open"
                hit = None if fresh else _cached(cache, rk, mode, spec)
                (found.append(hit) if hit else todo.append(spec))
                if spec.name != "truth" and sc.log is None:
                    hit = None if fresh else _cached(cache, rk, "closed", spec)
                    (found.append(hit) if hit else closed.append(spec))
            if todo:
                jobs.append(_Job("open", sc, seed, tuple(todo), suite.version, suite.robot,
                                 str(cache), fresh, code))  # fmt: skip
            jobs += [_Job("closed", sc, seed, (spec,), suite.version, suite.robot, str(cache),
                          code=code)
                     for spec in closed]  # fmt: skip
    jobs.sort(key=lambda j: -j.cost)
    return jobs, found


def _run_jobs(
    jobs: list[_Job],
    workers: int,
    progress: bool,
    engine: str = "local",
    address: str | None = None,
    cache: Path | None = None,
) -> list[dict[str, Any]]:
    """Every job through :func:`~optistate_env.data.fanout.fan_out` (each writes its results
    into the cache as it finishes); the rows in the jobs' order, whatever order they finished
    in. A job that raised (or whose worker was lost) is a failure of each of its runs."""
    if not jobs:
        return []  # all cached: no engine to start
    rows_of: dict[int, list[dict[str, Any]]] = {}
    items = list(enumerate(jobs))
    results = fan_out(_run_item, items, engine=engine, workers=workers, address=address,
                      out=cache, desc="leaderboard", unit="job", progress=progress)  # fmt: skip
    with closing(results):
        for (i, job), rows in results:
            if isinstance(rows, BaseException):  # it raised, or its worker was lost
                rows = [
                    {
                        "scenario": job.scenario.name,
                        "seed": job.seed,
                        "mode": job.kind,
                        "estimator": s.label,
                        "name": s.name,
                        "options": s.options,
                        "status": "failed",
                        "reason": f"the job failed: {_error(rows)}",
                    }
                    for s in job.specs
                ]
            rows_of[i] = rows
            failed = [r["estimator"] for r in rows if r["status"] != "ok"]
            log.info(
                "leaderboard %s seed %d %s %s%s",
                job.scenario.name,
                job.seed,
                job.kind,
                ",".join(s.label for s in job.specs),
                f" (failed: {','.join(failed)})" if failed else "",
            )
    return [r for i in sorted(rows_of) for r in rows_of[i]]


def _run_item(item: tuple[int, _Job]) -> list[dict[str, Any]]:
    return _run_job(item[1])


def run_leaderboard(
    suite: Suite | str | Path | None = None,
    estimators_: Any = "all",
    out: str | Path = "runs/leaderboard",
    *,
    workers: int | None = 2,
    cache: str | Path | None = None,
    checkpoint: str | None = None,
    fresh: bool = False,
    progress: bool = True,
    plots: bool = True,
    settings: dict[str, Any] | None = None,
    engine: str = "local",
    address: str | None = None,
) -> dict[str, Any]:
    """Run (or complete from the cache) the leaderboard of ``estimators_`` on ``suite`` and
    write ``leaderboard.md``, ``leaderboard.json`` and ``plots/`` into ``out``; returns the
    JSON document.

    ``suite``: a :class:`Suite` (e.g. ``load_suite().select(...)``) or its folder (None:
    ``configs/leaderboard``); ``cache``: the cache folder (None: ``out/cache``); ``fresh``:
    re-run what the cache holds; ``settings``: the command line's, recorded with the results;
    ``engine``, ``address``: where the jobs run (:func:`~optistate_env.data.fanout.fan_out`;
    ``engine="ray"``: one Ray task per job, ``workers`` at once, the cache a folder every node
    can write).

    Raises:
        ValueError: a bad suite or estimator, an ``out`` folder holding results of another
            suite version; with ``engine="ray"``, an unreachable ``address``, a node with other
            package versions or one that cannot write the cache (before any job runs).
    """
    check_engine(engine)
    if not isinstance(suite, Suite):
        suite = load_suite(suite)
    specs = resolve_estimators(estimators_, checkpoint)
    out = Path(str(out))
    if (out / "leaderboard.json").is_file():
        check_comparable(load_results(out), suite.version, f"out={out}")
    cache_dir = Path(str(cache)) if cache is not None else out / "cache"
    n = max(1, int(workers or os.cpu_count() or 1))
    t0 = time.perf_counter()
    code = code_version()
    # the path every node writes the results at (a Ray worker's working folder is its own)
    jobs_cache = cache_dir.absolute() if engine == "ray" else cache_dir
    jobs, found = _jobs(suite, specs, jobs_cache, fresh, code)
    other = sorted({str(r.get("code", "")) for r in found} - {code})
    if other:
        log.warning("leaderboard: %d cached results were made by other code (%s; this is %s): "
                    "fresh=true runs them again", sum(r.get("code") != code for r in found),
                    ", ".join(other), code)  # fmt: skip
    log.info(
        "leaderboard %s v%s: %d scenarios, %d estimators; %d jobs to run, %d results cached",
        suite.name,
        suite.version,
        len(suite.scenarios),
        len(specs),
        len(jobs),
        len(found),
    )
    ran = _run_jobs(jobs, min(n, max(len(jobs), 1)), progress, engine, address, cache_dir)
    wall = time.perf_counter() - t0
    doc = leaderboard_doc(suite, specs, found + ran, cache_dir)
    doc["run"] = {
        "settings": dict(settings or {}),
        "engine": engine,
        "workers": n,
        "code": code,
        "cached_code": other,
        "wall_seconds": wall,
        "jobs_run": len(jobs),
        "results_run": len(ran),
        "results_cached": len(found),
        "cache": str(cache_dir),
    }
    write_leaderboard(out, doc, cache_dir, plots=plots)
    return doc
