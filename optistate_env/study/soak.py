"""Soak: a long run of ``OptiState/ClosedLoop-v0`` in one process, measuring what only time
shows: memory growth, falls, and whether any observation ever goes non-finite.

>>> from optistate_env.study.soak import soak
>>> out = soak(terrain="flat", estimator="optistate_kf", seconds=3600.0)   # ~6-10 min wall
>>> out["memory"]["growth_percent"], out["falls"], out["non_finite_observations"]

The env runs with ``feedback="action"``; the action is the estimator's estimate (``truth``: the
true state; any other registered estimator: the env's ``kf_state`` from it) or any
``policy(obs, info) -> action``. A fall is recorded (simulated time, episode, trunk position)
and the env is reset with the next seed; so is the end of an episode. Every tick, every
observation key is checked: the number of ticks with a non-finite value and the largest
``|value|`` are reported. Memory is the process's resident set size read from
``/proc/self/statm`` (no psutil), sampled every ``sample_every`` simulated seconds; its growth
is measured from the first sample at or after ``reference_seconds`` to the last one (the first
minutes include one-off allocations: compiled kernels, the solver's workspace, caches).

``optistate bench only=soak`` runs one simulated hour on flat ground with the KF fed to the MPC
(:func:`optistate_env.bench.soak.bench_soak`); the endurance checks reuse :func:`soak` with
their own settings.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numba as nb
import numpy as np

from optistate_env import estimators

__all__ = ["rss_bytes", "soak"]

log = logging.getLogger(__name__)


def rss_bytes() -> int:
    """This process's resident set size, bytes (``/proc/self/statm``'s second field × the page
    size).

    Raises:
        RuntimeError: no ``/proc`` (not Linux): the soak's memory figures need it.
    """
    try:
        with open("/proc/self/statm") as f:
            resident = int(f.read().split()[1])
    except OSError as exc:
        raise RuntimeError(
            f"rss: expected /proc/self/statm (Linux), could not read it: {exc}"
        ) from exc
    return resident * os.sysconf("SC_PAGE_SIZE")


@nb.njit(cache=True)
def _abs_max(a):  # pragma: no cover - compiled
    """(largest |entry| over the finite entries, whether every entry is finite)."""
    m, finite = 0.0, True
    for v in a.flat:
        if np.isfinite(v):
            m = max(m, abs(v))
        else:
            finite = False
    return m, finite


def _policy(estimator: str | Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    if callable(estimator):
        return estimator
    if not isinstance(estimator, str):
        raise ValueError(
            f"soak estimator: expected a registry name ({estimators.available()}) or a policy "
            f"(obs, info) -> action, got {estimator!r}"
        )
    (spec,) = estimators.parse_specs([estimator])  # unknown names: listing available()
    if spec.name == "truth":
        return lambda obs, info: np.asarray(info["true_state"], dtype=np.float32)
    return lambda obs, info: obs["kf_state"]  # the env's own estimator (estimator=)


def soak(
    terrain: str = "flat",
    estimator: str | Callable[[Any, Any], Any] = "optistate_kf",
    seconds: float = 3600.0,
    seed: int = 0,
    episode_seconds: float = 600.0,
    sample_every: float = 10.0,
    reference_seconds: float = 300.0,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Run ``seconds`` of simulated time; see the module docstring for what is measured.

    Args:
        terrain: the env's terrain.
        estimator: what feeds the MPC: an estimator of the registry
            (:func:`optistate_env.estimators.available`, or one instance in the short form;
            ``truth`` reads the truth, any other runs as the env's own ``estimator=``) or a
            policy ``(obs, info) -> action``.
        seconds: simulated seconds in all (over as many episodes as it takes).
        seed: seed of the first episode; episode ``k`` is reset with ``seed + k``.
        episode_seconds: the env's episode length (each end resets the env).
        sample_every: simulated seconds between memory samples.
        reference_seconds: memory growth is measured from here to the end.
        **env_kwargs: other ``OptiState/ClosedLoop-v0`` keywords (``command``, ``depth``, …).

    Returns:
        A JSON-ready dict: ``simulated_seconds``, ``wall_seconds``, ``steps``, ``steps_per_s``,
        ``episodes``, ``falls`` (list of ``{"time", "episode", "episode_time", "position"}``),
        ``n_falls``, ``memory`` (``samples`` as ``[sim_s, rss_MiB]``, ``reference_mib``,
        ``final_mib``, ``growth_percent``), ``non_finite_observations``, ``max_abs_obs``, and
        the env's counters summed over episodes (``action_fallbacks``, ``mpc_fallbacks``,
        ``rejected_measurements``).
    """

    if not (isinstance(seconds, (int, float)) and seconds > 0):
        raise ValueError(f"soak seconds: expected a positive number, got {seconds!r}")
    if not (isinstance(sample_every, (int, float)) and sample_every > 0):
        raise ValueError(f"soak sample_every: expected a positive number, got {sample_every!r}")
    policy = _policy(estimator)
    # the env runs its OptiState KF under a policy or truth, else the named estimator itself
    reads_obs = callable(estimator) or estimators.parse_specs([estimator])[0].name == "truth"
    filt = "optistate_kf" if reads_obs else estimator
    kwargs = {"estimator": filt, "episode_seconds": episode_seconds} | env_kwargs
    env = gym.make("OptiState/ClosedLoop-v0", terrain=terrain, feedback="action", **kwargs)
    dt = env.unwrapped.dt
    n_steps = round(seconds / dt)
    every = max(1, round(sample_every / dt))
    obs, info = env.reset(seed=seed)
    episode, falls, truncations = 0, [], 0
    counters = dict.fromkeys(("action_fallbacks", "mpc_fallbacks", "rejected_measurements"), 0)
    non_finite, max_abs = 0, 0.0
    samples: list[list[float]] = [[0.0, rss_bytes() / 2**20]]
    t0 = time.perf_counter()
    for k in range(1, n_steps + 1):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        bad = False
        for v in obs.values():
            m, finite = _abs_max(v)
            max_abs = max(max_abs, m)
            bad = bad or not finite
        non_finite += bad
        if k % every == 0:
            samples.append([k * dt, rss_bytes() / 2**20])
            if k % (every * 6) == 0:
                log.info("soak: %.0f s simulated, RSS %.1f MiB, %d falls", k * dt,
                         samples[-1][1], len(falls))  # fmt: skip
        if term or trunc:
            for name in counters:
                counters[name] += int(info[name])
            if term:
                x = info["true_state"]
                falls.append({"time": k * dt, "episode": episode,
                              "episode_time": float(info["time"]),
                              "position": [float(v) for v in x[3:6]]})  # fmt: skip
            else:
                truncations += 1
            episode += 1
            obs, info = env.reset(seed=seed + episode)
    wall = time.perf_counter() - t0
    for name in counters:  # the episode in progress
        counters[name] += int(info[name])
    env.close()
    ref = next((s for s in samples if s[0] >= reference_seconds - 1e-9), samples[-1])
    final = samples[-1]
    return {
        "terrain": terrain,
        "estimator": estimator if isinstance(estimator, str) else "policy",
        "seed": seed,
        "simulated_seconds": n_steps * dt,
        "wall_seconds": wall,
        "steps": n_steps,
        "steps_per_s": n_steps / wall,
        "episodes": episode + 1,
        "truncations": truncations,
        "falls": falls,
        "n_falls": len(falls),
        "non_finite_observations": int(non_finite),
        "max_abs_obs": float(max_abs),
        **counters,
        "memory": {
            "samples": samples,
            "reference_seconds": ref[0],
            "reference_mib": ref[1],
            "final_seconds": final[0],
            "final_mib": final[1],
            "growth_percent": 100.0 * (final[1] - ref[1]) / ref[1],
        },
    }
