"""Collection: TorchRL collectors run an env with an estimator policy into a dataset on disk.

**Exact counts.** ``trajectories=T seconds=S`` writes exactly ``T`` trajectories per terrain,
each a whole episode of ``S`` seconds (``round(S / dt)`` ticks) or shorter where the robot fell
(``fell`` on its last tick); ``done`` is true on the last tick of each and nowhere else. The
counts do not depend on ``workers``, ``frames_per_batch`` or the terrain list.

**One seed per trajectory.** Trajectory ``k`` (``0 ≤ k < T``) of terrain ``t`` has the seed
:func:`trajectory_seed` ``= seed + 1000·TERRAINS.index(t) + k`` and is one episode of an env
reset with ``reset(seed=that)``: it depends on its seed and the settings only, never on the
worker count, the batch size or the trajectories run before it in the same worker (tested bit
for bit). Each terrain runs one collector (``Collector`` for one worker, ``MultiSyncCollector``
for more); the terrain's seeds are dealt round-robin to its workers, and each worker's env
resets with the next seed of its list at the start of every episode. A worker whose list is
exhausted idles (cheap steps that repeat its last observation, marked ``traj_seed = -1`` and
discarded) until the others finish; the collector is stopped once every trajectory is written.

**Resume, append and duplicates.** Every trajectory's (seed, terrain, policy, settings key) is
recorded in the dataset (:mod:`optistate_env.data.dataset`). The settings are what determines
the data besides seed, terrain and policy (:func:`collect_settings`: env id, seconds, command,
feedback, depth, baseline, the env's fixed rates and filter, the learned policy's checkpoint
digest). ``resume=true`` collects only the trajectories of the target (same settings, same
seeds) that are not in the dataset yet, so an interrupted then resumed collection holds the
same trajectories, bit for bit, as an uninterrupted one. ``append=true`` adds the whole target
as a new shard and is refused if any of its trajectories is already there (a repeat would be
bit-identical and could land in both splits).

**Mixed with the truth.** ``beta=β`` (in [0, 1]; only where the action feeds the MPC, as in
``ClosedLoop-v0``) wraps the policy in :class:`MixedWithTruth`: the MPC gets
``est + β·(truth − est)`` each tick (DAgger's mixture, ``optistate dagger``); β is part of the
settings key, and the stored ``action`` is what the MPC got. Unset, nothing changes.

**Interrupts.** Ctrl-C (SIGINT) or SIGTERM during a collection stops it cleanly: the workers
ignore SIGINT (the main process alone handles it), every complete trajectory is kept, the one in
progress is dropped, the shard is closed marked interrupted, one log line says what was kept and
how to resume, and :class:`CollectionInterrupted` is raised (``optistate collect`` exits 130 for
SIGINT, 143 for SIGTERM, without a traceback). A trajectory being written when the signal comes
is finished first. OSQP swallows a SIGINT that arrives during an MPC solve (it installs its own
handler for each solve and aborts it): the env reports that solve's status, and the collection
treats it as the Ctrl-C it was (in a worker process, the trajectory starts again from its seed,
so no aborted solve ever reaches the data).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.registration import load_env_creator
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import Composite, Unbounded
from tqdm import tqdm

from optistate_env import estimators
from optistate_env.conventions import INPUT_COLUMNS, INPUT_SLICES
from optistate_env.data.dataset import DatasetWriter, open_dataset, settings_key
from optistate_env.data.policies import make_policy
from optistate_env.envs.base import ENV_KWARGS, check_start_pose
from optistate_env.envs.torchrl import OptiStateTorchEnv
from optistate_env.sim.commands import paper_command_mode
from optistate_env.sim.terrain import TERRAINS, terrain_list

__all__ = [
    "COLLECT_DEFAULTS",
    "CollectionInterrupted",
    "MixedWithTruth",
    "check_beta",
    "collect",
    "collect_settings",
    "trajectory_seed",
]

log = logging.getLogger(__name__)

COLLECT_DEFAULTS: dict[str, Any] = {
    "out": "runs/dataset",
    "env": "OptiState/Estimation-v0",
    "terrains": "all",  # comma-separated, or "all"
    "trajectories": 1,  # per terrain
    "seconds": 20.0,  # per trajectory (episode length)
    "policy": "optistate_kf",  # a registry name: optistate_kf | truth | gru
    "checkpoint": None,  # for policy=gru
    # the env's filter, whose x̂ the stored features hold and a gru policy reads (None: the
    # env's default, the OptiState KF); a policy named after it feeds its estimate to the MPC
    "estimator": None,
    # None, or β in [0, 1]: the action fed to the MPC is est + β·(truth − est), angles wrapped
    # (est: the policy's estimate; DAgger's mixture, docs/learning.md); needs feedback=action
    "beta": None,
    "feedback": None,  # None: the env's default
    # paper (straight on slippery/incline, random elsewhere) | random | straight
    "command": "paper",
    "depth": True,  # store depth frames (60 Hz)
    "baseline": True,  # also run the baseline filter and store its estimate (baseline_state)
    # origin (facing +x) | random (x, y in ±5 m, yaw in [−π, π), from the trajectory's seed);
    # from Python also a fixed (x, y, yaw)
    "start_pose": "origin",
    "workers": 2,  # local: collector workers per terrain; ray: trajectories run at once
    "frames_per_batch": 400,  # per worker
    # local (TorchRL collectors on this machine) | ray (one Ray task per trajectory,
    # optistate_env.data.ray_engine; the same data)
    "engine": "local",
    "address": None,  # engine=ray: the cluster (None: RAY_ADDRESS; neither: a local Ray)
    "seed": 0,  # trajectory k of terrain t: seed + 1000·t + k (trajectory_seed)
    "append": False,  # add the target as a new shard to an existing dataset
    "resume": False,  # collect only the trajectories of the target the dataset lacks
    "progress": True,
    "_timing": None,  # a dict to receive frames_per_s after the first batch (benchmarks)
    "_on_trajectory": None,  # a callable(terrain, seed) after each trajectory is written (tests)
    "_on_batch": None,  # a callable(terrain, rows) after each batch, in its worker (tests)
    "_worker_versions": None,  # engine=ray: a callable(versions) -> versions in the probe (tests)
}

# Collection settings that do not change the data (how it is run or where it goes).
_RUN_ONLY = ("out", "workers", "frames_per_batch", "append", "resume", "progress", "engine",
             "address")  # fmt: skip
ENGINES = ("local", "ray")


def trajectory_seed(seed: int, terrain: str, k: int) -> int:
    """The seed of trajectory ``k`` of ``terrain`` in a collection with base ``seed``:
    ``seed + 1000·TERRAINS.index(terrain) + k`` (the env is reset with it)."""
    return int(seed) + 1000 * list(TERRAINS).index(terrain) + int(k)


def _file_digest(path: str | os.PathLike[str]) -> str:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"checkpoint: expected a file, got {str(path)!r} (not found)")
    return "sha256:" + hashlib.sha256(p.read_bytes()).hexdigest()[:16]


def collect_estimator(cfg: dict[str, Any]) -> str:
    """The collection env's filter: ``cfg["estimator"]`` (a registered filter that can be a
    GRU's base, :func:`~optistate_env.data.rebase.check_base`), else the env's default."""
    from optistate_env.data.rebase import check_base  # rebase reads datasets: no import cycle

    name = cfg.get("estimator")
    if name is None:
        return str(ENV_KWARGS["estimator"])
    try:
        return estimators.canonical(check_base(name))
    except ValueError as e:
        raise ValueError(f"estimator: {str(e).removeprefix('model.base: ')}") from None


def collect_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The settings of a collection that determine its data besides seed, terrain and policy
    (their :func:`~optistate_env.data.dataset.settings_key` is recorded per trajectory)."""
    cfg = {**COLLECT_DEFAULTS, **cfg}
    return {
        "env": str(cfg["env"]),
        "seconds": float(cfg["seconds"]),
        "command": cfg["command"],
        "feedback": cfg["feedback"],
        "depth": bool(cfg["depth"]),
        "baseline": bool(cfg["baseline"]),
        "robot": ENV_KWARGS["robot"],
        "estimator": collect_estimator(cfg),
        "dt": ENV_KWARGS["dt"],
        "window": ENV_KWARGS["window"],
        "checkpoint": _file_digest(cfg["checkpoint"]) if cfg["policy"] == "gru" else None,
        # only where it is not the origin: the settings keys of earlier datasets stay valid
        **({"start_pose": pose} if (pose := _start_pose(cfg["start_pose"])) is not None else {}),
        # only where the truth is mixed in: likewise
        **({"beta": float(cfg["beta"])} if cfg["beta"] is not None else {}),
    }


class MixedWithTruth(TensorDictModuleBase):
    """DAgger's mixture of an estimator policy with the truth, per tick: ``action = est +
    β·(true_state − est)``, the angle differences (components 0:3) wrapped to (−π, π] (so the
    result keeps the estimate's unwrapped yaw branch), in float64, written as float32. β = 0 is
    the policy's estimate exactly, β = 1 the truth (up to 2π on the angles). The wrapped
    policy's other outputs (the GRU's ``mu``) are kept."""

    def __init__(self, policy: Any, beta: float) -> None:
        super().__init__()
        self.policy, self.beta = policy, float(beta)
        self.in_keys = list(dict.fromkeys([*policy.in_keys, "true_state"]))
        self.out_keys = list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        est = tensordict.get("action").to(torch.float64)
        d = tensordict.get("true_state").to(torch.float64) - est
        d[..., :3] = torch.atan2(torch.sin(d[..., :3]), torch.cos(d[..., :3]))
        return tensordict.set("action", (est + self.beta * d).to(torch.float32))


def check_beta(cfg: dict[str, Any]) -> float | None:
    """The ``beta`` setting, refused (``ValueError``) outside [0, 1], with ``policy=truth``, or
    where the action does not feed the MPC (the env's ``feedback`` other than ``action``)."""
    beta = cfg["beta"]
    if beta is None:
        return None
    if isinstance(beta, bool) or not isinstance(beta, (int, float)) or not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta: expected a number in [0, 1] (or null), got {beta!r}")
    if cfg["policy"] == "truth":
        raise ValueError("beta: policy=truth is the truth already; mix another policy with it")
    feedback = cfg["feedback"] or getattr(
        load_env_creator(gym.spec(str(cfg["env"])).entry_point), "default_feedback", None
    )
    if feedback != "action":
        raise ValueError(
            f"beta: mixes the truth into what feeds the MPC, the action; env {cfg['env']} with "
            f"feedback {feedback!r} does not feed it: use env=OptiState/ClosedLoop-v0 (or "
            "feedback=action)"
        )
    return float(beta)


def _start_pose(value: Any) -> str | list[float] | None:
    """The ``start_pose`` setting as the env takes it and a record stores it (JSON): None for
    the origin, ``"random"``, or ``[x, y, yaw]``; refuses anything else (``ValueError``)."""
    pose = check_start_pose(value)
    return list(pose) if isinstance(pose, tuple) else pose


class CollectionInterrupted(KeyboardInterrupt):
    """A collection stopped by SIGINT (Ctrl-C) or SIGTERM; what it wrote is kept.

    Attributes:
        signum: the signal (``signal.SIGINT`` also for a plain ``KeyboardInterrupt``).
        written: the counts written by this run (as :func:`collect` returns them).
    """

    def __init__(self, signum: int, written: dict[str, Any]) -> None:
        super().__init__(f"collection interrupted by signal {signum}")
        self.signum = signum
        self.written = written


class _Stop(KeyboardInterrupt):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


class _Signals:
    """SIGINT and SIGTERM raise :class:`_Stop` in the main process, once (a second Ctrl-C does
    not interrupt the workers' shutdown); inside :meth:`critical` (a trajectory being written)
    they are held until its end."""

    def __init__(self) -> None:
        self.held: int | None = None
        self.stopping = False  # a stop was raised: later signals do not cut the clean-up short
        self._critical = False

    def handler(self, signum: int, frame: Any) -> None:
        if self.stopping:
            return
        if self._critical:
            self.held = signum
            return
        self.stopping = True
        raise _Stop(signum)

    @contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield  # signals reach the main thread only; a plain KeyboardInterrupt still works
            return
        old = {s: signal.signal(s, self.handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    @contextmanager
    def critical(self) -> Iterator[None]:
        self._critical = True
        try:
            yield
        finally:
            self._critical = False
        if self.held is not None and not self.stopping:
            self.stopping = True
            raise _Stop(self.held)


# OSQP's solve status when a SIGINT arrived during it. OSQP (built with its interrupt listener)
# swaps in its own SIGINT handler for every solve, in every thread: a Ctrl-C then aborts that
# solve (an MPC fallback) and never reaches Python. Blocking SIGINT around the steps does not
# help: the process's other threads (torch's) take the signal instead, under OSQP's handler.
_INTERRUPTED = "interrupted"


class _EpisodeRun:
    """Where a :class:`_SeededEnv` is in its list of seeds."""

    __slots__ = ("controller", "finished", "last", "next", "seed")

    def __init__(self, controller: Any) -> None:
        self.controller = controller  # the env's locomotion controller (its last MPC solve)
        self.next = 0  # index of the current (or next) seed
        self.seed = -1  # the running episode's seed, -1 when idle
        self.finished = False  # the running episode has ended (terminated or truncated)
        self.last: dict[str, torch.Tensor] | None = None  # the last packed output


class _SeededEnv(OptiStateTorchEnv):
    """A worker's env: one episode per seed of ``seeds``, each from ``reset(seed=s)``, with the
    seed in the observation as ``traj_seed``; after the last, idle steps (``traj_seed = -1``)
    that repeat the last observation without simulating.

    A step whose MPC solve OSQP aborted on SIGINT is the swallowed Ctrl-C: in the main process
    (``in_main``) it raises :class:`_Stop`; in a worker process (whose SIGINT the main process
    also got, or a stray one) the episode restarts from its seed, and the collection sees its
    ``time`` restart at 0 and drops the spoilt attempt.
    """

    def __init__(
        self, env_id: str, info_keys: list[str], seeds: list[int], in_main: bool, **kwargs: Any
    ) -> None:
        super().__init__(env_id, info_keys, **kwargs)
        self._env_id, self._env_kwargs = env_id, kwargs
        specs = dict(self.observation_spec.items())
        specs["traj_seed"] = Unbounded(shape=(), dtype=torch.int64)
        self.observation_spec = Composite(specs, shape=torch.Size([]))
        self._seeds = [int(s) for s in seeds]
        self._in_main = in_main
        # per-step state on a plain object: EnvBase is a torch Module, whose attribute
        # assignment costs microseconds (checks for parameters, buffers and modules)
        self._run = _EpisodeRun(getattr(self._env.unwrapped, "controller", None))

    def _pack(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, torch.Tensor]:
        out = super()._pack(obs, info)
        run = self._run
        out["traj_seed"] = torch.tensor(run.seed, dtype=torch.int64)
        run.last = out
        return out

    def _idle(self, step: bool) -> TensorDict:
        out = {k: v.clone() for k, v in self._run.last.items()}
        out["traj_seed"] = torch.tensor(-1, dtype=torch.int64)
        false = torch.zeros(1, dtype=torch.bool)
        out |= {"done": false, "terminated": false.clone(), "truncated": false.clone()}
        if step:
            out["reward"] = torch.zeros(1, dtype=torch.float32)
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))

    def _reset(self, tensordict=None, **kwargs: Any):
        run = self._run
        if run.finished:  # a reset before any step (the collector's own) reruns the seed
            run.next += 1
            run.finished = False
        if run.next < len(self._seeds):
            run.seed = self._seeds[run.next]
            return super()._reset(tensordict, seed=run.seed)
        run.seed = -1
        if run.last is None:  # no seed at all: one real reset gives the idle observation
            super()._reset(tensordict)
        return self._idle(step=False)

    def _step(self, tensordict):
        run = self._run
        if run.seed < 0:
            return self._idle(step=True)
        out = super()._step(tensordict)
        sol = getattr(run.controller, "last_solve", None)
        if sol is not None and sol.status == _INTERRUPTED:
            return self._interrupted(out)
        if out.get("done").item():
            run.finished = True
        return out

    def _interrupted(self, out: TensorDict) -> TensorDict:
        if self._in_main:
            raise _Stop(signal.SIGINT)
        run = self._run
        log.warning(
            "collect: an MPC solve was interrupted (SIGINT): seed %d starts again", run.seed
        )
        # in a new env: the first depth frame after a reset with the same terrain parameters
        # (the same seed again) differs in the last bits from a new world's
        self._env.close()
        self._env = gym.make(self._env_id, **self._env_kwargs)
        run.controller = getattr(self._env.unwrapped, "controller", None)
        restart = super()._reset(None, seed=run.seed)
        restart.update(out.select("reward"))  # a step's output, not done
        return restart


def _env_fn(
    env_id: str,
    seeds: list[int],
    info_keys: list[str],
    main_pid: int,
    **kwargs: Any,
) -> _SeededEnv:
    """A worker's env. In a worker process (not ``main_pid``) SIGINT is ignored: Ctrl-C reaches
    the whole process group, and the main process alone stops the collection cleanly (it shuts
    the workers down)."""
    in_main = os.getpid() == main_pid
    if not in_main and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return _SeededEnv(env_id, info_keys, seeds, in_main, **kwargs)


class _TrajectoryBuffer:
    """Rows of one running trajectory, until it ends."""

    def __init__(self) -> None:
        self.ticks: list[TensorDict] = []
        self.frames: list[tuple[np.ndarray, float, int]] = []
        self.n = 0


# The info keys a dataset stores (the collector carries only these: each key costs per step).
_INFO_KEYS = ["true_state", "command", "inputs", "time", "depth_frame", "depth_new"]


def _rows_of(batch: TensorDict, depth: bool, baseline: bool) -> TensorDict:
    """Per-tick columns of a (T,) collector batch (root = the observation and its info; the
    collector keeps only reward and done flags under "next": ``fell`` is the transition's
    ``terminated``, the env's only cause of termination)."""
    nxt = batch["next"]
    inputs = batch["inputs"]
    rows = TensorDict(
        {
            **{k: inputs[:, sl].reshape(-1, *INPUT_COLUMNS[k]) for k, sl in INPUT_SLICES.items()},
            "features": batch["sensor_window"][:, -1],
            "kf_cov": batch["kf_cov"],
            "true_state": batch["true_state"],
            "action": batch["action"],
            "command": batch["command"],
            "reward": nxt["reward"].reshape(-1),
            "time": batch["time"],
            "fell": nxt["terminated"].reshape(-1),
            "done": nxt["done"].reshape(-1),
            "depth_frame": batch["depth_frame"]
            if depth
            else torch.full_like(batch["depth_frame"], -1),
        },
        batch.batch_size,
    )
    if baseline:
        rows["baseline_state"] = batch["baseline_state"]
    return rows


def _differences(a: dict[str, Any], b: dict[str, Any]) -> str:
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(f"{k}: {a.get(k)!r} there, {b.get(k)!r} here" for k in keys)


def _plan(
    cfg: dict[str, Any], out: Path, terrains: list[str], settings: dict[str, Any]
) -> tuple[dict[str, list[int]], int, int]:
    """Which seeds to collect per terrain, the target's size and how many of it exist. Refuses
    (``ValueError``, nothing touched) what must not be written."""
    n_traj = int(cfg["trajectories"])
    target = {t: [trajectory_seed(cfg["seed"], t, k) for k in range(n_traj)] for t in terrains}
    n_target = n_traj * len(terrains)
    if not (out / "meta.json").exists():
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            found = sorted(p.name for p in out.iterdir())[:5] if out.is_dir() else []
            raise ValueError(
                f"collect: {out} is not empty and is not a dataset (no meta.json; it holds "
                f"{found}); refusing to write beside its files: choose a new or empty folder"
            )
        return target, n_target, 0
    if not (cfg["append"] or cfg["resume"]):
        raise ValueError(
            f"{out} already holds a dataset: pass append=true to add to it, or resume=true to "
            "complete an interrupted collection"
        )
    ds = open_dataset(out)  # refuses other schemas
    key, policy = settings_key(settings), str(cfg["policy"])
    have: dict[tuple[int, str], int] = {}
    for tid, r in ds.trajectory_records().items():
        # records of earlier versions name the policy kf / oracle / learned
        if r["settings_key"] == key and estimators.canonical(r["policy"]) == policy:
            have[(r["seed"], r["terrain"])] = tid
    if cfg["append"] and not cfg["resume"]:
        repeats = [(s, t) for t, seeds in target.items() for s in seeds if (s, t) in have]
        if repeats:
            s, t = repeats[0]
            free = max(hs - trajectory_seed(0, ht, 0) for hs, ht in have) + 1  # past every k
            raise ValueError(
                f"collect append=true: {len(repeats)} of the {n_target} trajectories would "
                f"repeat ones already in {out} (e.g. seed {s} on {t}, policy {policy}, the same "
                f"settings: trajectory {have[(s, t)]}); a repeat is bit-identical and could "
                f"land in both splits. Use resume=true to collect only the missing ones, or "
                f"another seed= (seed={free} starts past every seed there)"
            )
        return target, n_target, 0
    done = sum((s, t) in have for t, seeds in target.items() for s in seeds)
    if not have and ds.n_trajectories:
        last = ds.meta["settings"].get(ds.trajectory_records()[ds.n_trajectories - 1]
                                       ["settings_key"], {})  # fmt: skip
        raise ValueError(
            f"collect resume=true: {out} holds no trajectory of this policy ({policy}) and these "
            f"settings ({_differences(last, settings) or 'policy differs'}): run with the "
            "original settings to resume, or append=true to add these"
        )
    missing = {t: [s for s in seeds if (s, t) not in have] for t, seeds in target.items()}
    return {t: s for t, s in missing.items() if s}, n_target, done


def collect(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run the collection described by ``cfg`` (keys of :data:`COLLECT_DEFAULTS`).

    Returns:
        ``{"trajectories", "ticks", "frames", "falls"}`` written by this run, and ``target``
        (trajectories the settings ask for) and ``complete`` (of those, now in the dataset).

    Raises:
        ValueError: bad settings, or a dataset that must not be written to (nothing touched).
        CollectionInterrupted: SIGINT or SIGTERM; the complete trajectories are kept.
    """
    unknown = sorted(set(cfg) - set(COLLECT_DEFAULTS))
    if unknown:
        raise ValueError(
            f"collect: unknown setting(s) {unknown}: expected {sorted(COLLECT_DEFAULTS)}"
        )
    cfg = {**COLLECT_DEFAULTS, **cfg}
    out = Path(cfg["out"])
    terrains = terrain_list(cfg["terrains"])
    workers = int(cfg["workers"])
    if workers < 1:
        raise ValueError(f"workers: expected at least 1, got {workers}")
    n_traj, seconds = int(cfg["trajectories"]), float(cfg["seconds"])
    if n_traj < 1 or seconds <= 0:
        raise ValueError(
            f"trajectories and seconds: expected positive values, got {n_traj} and {seconds}"
        )
    if int(cfg["seed"]) < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {cfg['seed']}")
    if int(cfg["frames_per_batch"]) < 1:
        raise ValueError(f"frames_per_batch: expected at least 1, got {cfg['frames_per_batch']}")
    if cfg["engine"] not in ENGINES:
        raise ValueError(f"engine: expected one of {list(ENGINES)}, got {cfg['engine']!r}")
    # refuses unknown policies, and a GRU trained over another filter than the env's
    policy = make_policy(cfg["policy"], cfg["checkpoint"], collect_estimator(cfg))
    beta = check_beta(cfg)
    if beta is not None:
        policy = MixedWithTruth(policy, beta)
    settings = collect_settings(cfg)
    todo, n_target, n_done = _plan(cfg, out, terrains, settings)
    written = {"trajectories": 0, "ticks": 0, "frames": 0, "falls": 0}
    if not todo:
        log.info("collect: nothing to collect: all %d trajectories of the target are in %s",
                 n_target, out)  # fmt: skip
        return {**written, "target": n_target, "complete": n_done}

    if cfg["engine"] == "ray":
        return _collect_on_ray(cfg, out, todo, policy, settings, n_target, n_done)
    return _collect_local(cfg, out, todo, policy, settings, n_target, n_done)


def _shard_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The settings a shard records: the user's, without the internal ones, the address, and
    the engine where it is the default (so local shards read as they did before engines)."""
    skip = {"address"} | ({"engine"} if cfg["engine"] == "local" else set())
    return {k: v for k, v in cfg.items() if not k.startswith("_") and k not in skip}


def _collect_on_ray(
    cfg: dict[str, Any],
    out: Path,
    todo: dict[str, list[int]],
    policy: Any,
    settings: dict[str, Any],
    n_target: int,
    n_done: int,
) -> dict[str, Any]:
    """``engine=ray``: the cluster checked before anything is written, then one Ray task per
    trajectory (:mod:`optistate_env.data.ray_engine`), written by this process as in
    :func:`_collect_local`."""
    from optistate_env.data.fanout import ray_engine as _ray_engine  # Ray is an extra

    ray_engine = _ray_engine()
    session = ray_engine.connect(cfg["address"], int(cfg["workers"]))
    try:
        nodes = ray_engine.preflight(out, cfg["_worker_versions"])
        log.info("collect engine=ray: %s, %d node(s)", session, nodes)
        run = functools.partial(ray_engine.collect_on_ray, cfg)
        return _collect_local(cfg, out, todo, policy, settings, n_target, n_done, run=run)
    finally:
        session.close()


def _collect_local(
    cfg: dict[str, Any],
    out: Path,
    todo: dict[str, list[int]],
    policy: Any,
    settings: dict[str, Any],
    n_target: int,
    n_done: int,
    run: Any = None,
) -> dict[str, Any]:
    """Write the trajectories of ``todo`` into a new shard of ``out``: by ``run(todo, policy,
    writer, settings, signals, written, bar)`` (the Ray engine), or, by default, one TorchRL
    collector per terrain on this machine."""
    written = {"trajectories": 0, "ticks": 0, "frames": 0, "falls": 0}
    workers = int(cfg["workers"])
    seconds = float(cfg["seconds"])
    dt = ENV_KWARGS["dt"]
    n_todo = sum(len(s) for s in todo.values())
    depth, baseline = bool(cfg["depth"]), bool(cfg["baseline"])
    writer = DatasetWriter(
        out,
        _shard_config(cfg),
        n_todo * round(seconds / dt),
        n_todo * (int(seconds * 60.0) + 2) if depth else 0,  # the frame at reset, then 60 Hz
        optional=("baseline_state",) if baseline else (),
    )
    signals = _Signals()
    bar = tqdm(total=n_todo, unit="traj", desc="collect", disable=not cfg["progress"])
    with signals.installed():
        try:
            if run is not None:
                run(todo, policy, writer, settings, signals, written, bar)
            else:
                for terrain, seeds in todo.items():
                    _collect_terrain(cfg, terrain, seeds, policy, workers, writer, settings,
                                     signals, written, bar)  # fmt: skip
        except KeyboardInterrupt as e:
            signals.stopping = True  # a second Ctrl-C does not cut this short
            bar.close()
            writer.close(interrupted=True)
            done = n_done + written["trajectories"]
            log.error(
                "collect: interrupted; kept %d complete trajectories in %s (%d of the target "
                "%d); run the same command with resume=true to collect the rest",
                written["trajectories"], out, done, n_target,
            )  # fmt: skip
            signum = int(getattr(e, "signum", signal.SIGINT))
            raise CollectionInterrupted(
                signum, {**written, "target": n_target, "complete": done}
            ) from None
    bar.close()
    writer.close()
    log.info("wrote %s: %s", out, written)
    return {**written, "target": n_target, "complete": n_done + written["trajectories"]}


def _collect_terrain(
    cfg: dict[str, Any],
    terrain: str,
    seeds: list[int],
    policy: Any,
    workers: int,
    writer: DatasetWriter,
    settings: dict[str, Any],
    signals: _Signals,
    written: dict[str, int],
    bar: Any,
) -> None:
    """The trajectories of ``seeds`` on ``terrain``, each written when it ends."""
    depth, baseline = bool(cfg["depth"]), bool(cfg["baseline"])
    info_keys = _INFO_KEYS + (["baseline_state"] if baseline else [])
    command = paper_command_mode(terrain) if cfg["command"] == "paper" else cfg["command"]
    kwargs = {
        "terrain": terrain,
        "episode_seconds": float(cfg["seconds"]),
        "depth": depth,
        "command": command,
        "baseline": baseline,
        "estimator": settings["estimator"],
    }
    if cfg["feedback"]:
        kwargs["feedback"] = cfg["feedback"]
    if settings.get("start_pose") is not None:
        kwargs["start_pose"] = settings["start_pose"]
    n_workers = min(workers, len(seeds))  # a worker without a seed would only idle
    fns = [
        functools.partial(
            _env_fn, cfg["env"], seeds[w::n_workers], info_keys, os.getpid(), **kwargs
        )
        for w in range(n_workers)
    ]
    common = dict(
        frames_per_batch=int(cfg["frames_per_batch"]) * n_workers,
        total_frames=-1,  # stopped below, once every trajectory is written
        auto_register_policy_transforms=False,  # the policies are stateless
        trust_policy=True,  # ours write "action" only; skips the per-step output checks
        compact_obs=True,  # no ("next", obs) copies: the next root has them
    )
    collector = None
    terrain_index = list(TERRAINS).index(terrain)
    buffers: dict[int, _TrajectoryBuffer] = {}
    remaining = set(seeds)

    def flush(seed: int) -> None:
        buf = buffers.pop(seed)
        ticks = torch.cat(buf.ticks)
        ticks["terrain"] = torch.full((ticks.shape[0],), terrain_index, dtype=torch.int64)
        frames = None
        if buf.frames:
            frames = TensorDict(
                {
                    "depth_mm": torch.from_numpy(np.stack([f[0] for f in buf.frames])),
                    "time": torch.tensor([f[1] for f in buf.frames], dtype=torch.float64),
                    "local_tick": torch.tensor([f[2] for f in buf.frames]),
                },
                [len(buf.frames)],
            )
        with signals.critical():
            writer.add_trajectory(
                ticks, frames, seed=seed, policy=str(cfg["policy"]), settings=settings
            )
            remaining.discard(seed)
            written["trajectories"] += 1
            written["ticks"] += ticks.shape[0]
            written["frames"] += 0 if frames is None else frames.shape[0]
            written["falls"] += int(ticks["fell"].any())
        bar.update(1)
        if cfg["_on_trajectory"] is not None:
            cfg["_on_trajectory"](terrain, seed)

    try:
        if n_workers == 1:
            # trajectories are told apart by their seed, not the collector's ids
            collector = Collector(fns[0], policy, track_traj_ids=False, **common)
        else:
            collector = MultiSyncCollector(fns, policy, **common)
        t_first = None
        n_after_first = 0
        for batch in collector:
            if t_first is None:
                t_first = time.perf_counter()
                counted = False
            else:
                counted = True
            parts = [batch] if batch.ndim == 1 else list(batch.unbind(0))
            for part in parts:
                tseed = part["traj_seed"]
                for seed in torch.unique_consecutive(tseed).tolist():
                    if seed < 0:
                        continue  # an idle worker's steps
                    sel = part[tseed == seed]
                    rows = _rows_of(sel, depth, baseline)
                    if counted:
                        n_after_first += rows.shape[0]
                    starts = torch.nonzero(rows["time"] == 0.0).reshape(-1).tolist()
                    if starts and (starts[-1] > 0 or seed in buffers):
                        # the episode started again from its seed (a worker's interrupted
                        # solve): the spoilt attempt is dropped
                        buffers.pop(seed, None)
                        sel, rows = sel[starts[-1] :], rows[starts[-1] :]
                    buf = buffers.setdefault(seed, _TrajectoryBuffer())
                    if depth:
                        # info["depth_frame"] counts frames from the episode's reset, which is
                        # the trajectory's start: it indexes this trajectory's frame list.
                        for i in torch.nonzero(sel["depth_new"].reshape(-1)).reshape(-1).tolist():
                            img = sel["depth"][i].numpy()
                            mm = np.clip(np.rint(img * 1000.0), 0, 32767).astype(np.int16)
                            buf.frames.append((mm, float(sel["time"][i]), buf.n + i))
                    buf.ticks.append(rows)
                    buf.n += rows.shape[0]
                    if cfg["_on_batch"] is not None:
                        cfg["_on_batch"](terrain, buf.n)
                    if bool(rows["done"][-1]):
                        flush(seed)
            if not remaining:
                break
        if cfg["_timing"] is not None and t_first is not None:
            cfg["_timing"]["frames_per_s"] = n_after_first / max(
                time.perf_counter() - t_first, 1e-9
            )
    finally:
        if collector is not None:
            collector.shutdown()
