"""The environments as TorchRL envs, two ways with the same keys, specs and values:

- :func:`make_torchrl_env`: TorchRL's ``GymEnv`` with an info reader that knows every ``info``
  key (the standard wrapper);
- :class:`OptiStateTorchEnv`: a native ``EnvBase`` that builds its tensordicts directly, at a
  fraction of the wrapper's per-step cost (what ``optistate collect`` runs).

>>> from optistate_env.envs.torchrl import make_torchrl_env
>>> env = make_torchrl_env("OptiState/Estimation-v0", terrain="flat")
>>> td = env.rollout(10)      # td["true_state"], td["next", "true_state"], ...
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, GymEnv
from torchrl.envs.gym_like import default_info_dict_reader

from optistate_env.conventions import N_INPUTS
from optistate_env.envs.base import REWARD_TERMS

__all__ = ["INFO_SPECS", "OptiStateTorchEnv", "info_reader", "make_torchrl_env"]

_TORCH_DTYPES = {np.dtype(np.float32): torch.float32, np.dtype(np.float64): torch.float64}

# info key -> (shape, dtype). Reward terms are added from REWARD_TERMS.
INFO_SPECS: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    "true_state": ((12,), torch.float64),
    "kf_state": ((12,), torch.float64),
    "baseline_state": ((12,), torch.float64),
    "command": ((3,), torch.float64),
    "inputs": ((N_INPUTS,), torch.float64),
    "time": ((), torch.float64),
    "rejected_measurements": ((), torch.int64),
    "mpc_fallbacks": ((), torch.int64),
    "action_fallbacks": ((), torch.int64),
    "depth_frame": ((), torch.int64),
    "depth_new": ((), torch.bool),
    "fell": ((), torch.bool),
    "left_terrain": ((), torch.bool),
    "pushing": ((), torch.bool),
}


def _all_specs() -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    return INFO_SPECS | {name: ((), torch.float64) for name in REWARD_TERMS}


def _is_numpy(v: Any) -> bool:
    return isinstance(v, (np.ndarray, np.generic))


def info_reader(keys: list[str] | None = None):
    """A TorchRL info-dict reader for ``keys`` (default: all) with exact specs."""
    specs = _all_specs()
    keys = list(specs) if keys is None else list(keys)
    unknown = [k for k in keys if k not in specs]
    if unknown:
        raise ValueError(f"unknown info key(s) {unknown}: expected some of {list(specs)}")
    spec = {k: Unbounded(shape=specs[k][0], dtype=specs[k][1]) for k in keys}

    class InfoReader(default_info_dict_reader):
        """TorchRL's default reader, with each value made a tensor before it is set:
        ``TensorDict.set`` on a NumPy value walks the ABC registry to classify it (about 35 µs a
        key, half a millisecond a step for the 15 keys), on a tensor it does not."""

        def __call__(self, info_dict: dict[str, Any], tensordict):
            for key in self.keys:
                if key in info_dict:
                    v = info_dict[key]  # the env's are NumPy: from_numpy is the cheap path
                    t = torch.from_numpy(np.asarray(v)) if _is_numpy(v) else torch.as_tensor(v)
                    tensordict.set(key, t)
                else:  # as the default reader: a missing key is filled with zeros
                    tensordict.set(key, self.info_spec[key].zero())
            return tensordict

    return InfoReader(keys, spec=spec)


def make_torchrl_env(
    env_id: str = "OptiState/Estimation-v0", info_keys: list[str] | None = None, **kwargs: Any
):
    """``torchrl.envs.GymEnv(env_id, **kwargs)`` with :func:`info_reader` attached."""
    env = GymEnv(env_id, **kwargs)
    return env.set_info_dict_reader(info_reader(info_keys))


class OptiStateTorchEnv(EnvBase):
    """One OptiState env as a native TorchRL env: the same keys, specs, seeding and values as
    :func:`make_torchrl_env` (``GymEnv`` plus :func:`info_reader`), built straight from the
    Gymnasium env's outputs.

    Why: ``GymEnv`` turns every observation, the reward, the done flags and each ``info`` key
    into tensors through its specs and ``TensorDict.set``'s checks, about 0.4 ms a step, as much
    as the simulation itself now costs; :func:`optistate_env.data.collect.collect` uses this env.
    Tests check the two give identical rollouts and that this one passes ``check_env_specs``.

    Args:
        env_id: a registered id (``OptiState/Estimation-v0`` or ``OptiState/ClosedLoop-v0``).
        info_keys: the ``info`` keys to carry (default: all, as :func:`info_reader`).
        **kwargs: the env's keywords (``gym.make``'s; unknown ones are refused there).
    """

    def __init__(
        self,
        env_id: str = "OptiState/Estimation-v0",
        info_keys: list[str] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(batch_size=torch.Size([]))
        self._env = gym.make(env_id, **kwargs)
        specs = _all_specs()
        keys = list(specs) if info_keys is None else list(info_keys)
        unknown = [k for k in keys if k not in specs]
        if unknown:
            raise ValueError(f"unknown info key(s) {unknown}: expected some of {list(specs)}")
        self._info_keys = keys
        obs = {}
        for name, box in self._env.observation_space.spaces.items():
            dtype = _TORCH_DTYPES[np.dtype(box.dtype)]
            obs[name] = Bounded(
                torch.as_tensor(box.low, dtype=dtype), torch.as_tensor(box.high, dtype=dtype),
                shape=box.shape, dtype=dtype,
            )  # fmt: skip
        # an info key of the same name as an observation replaces it, as GymEnv's reader does
        obs |= {k: Unbounded(shape=specs[k][0], dtype=specs[k][1]) for k in keys}
        self._obs_keys = [k for k in self._env.observation_space.spaces if k not in keys]
        self.observation_spec = Composite(obs, shape=torch.Size([]))
        box = self._env.action_space
        self.action_spec = Bounded(
            torch.as_tensor(box.low), torch.as_tensor(box.high), shape=box.shape,
            dtype=torch.float32,
        )  # fmt: skip
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        flag = Categorical(2, shape=(1,), dtype=torch.bool)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=()
        )

    @property
    def gym_env(self):
        """The Gymnasium env stepped underneath."""
        return self._env

    def _pack(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, torch.Tensor]:
        out = {k: torch.from_numpy(obs[k]) for k in self._obs_keys}
        for k in self._info_keys:
            out[k] = torch.from_numpy(np.asarray(info[k]))
        return out

    def _reset(self, tensordict=None, **kwargs: Any):
        obs, info = self._env.reset(seed=kwargs.get("seed"))
        out = self._pack(obs, info)
        false = torch.zeros(1, dtype=torch.bool)
        out |= {"done": false, "terminated": false.clone(), "truncated": false.clone()}
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))

    def _step(self, tensordict):
        action = tensordict.get("action").detach().cpu().numpy()
        obs, reward, terminated, truncated, info = self._env.step(action)
        out = self._pack(obs, info)
        out["reward"] = torch.tensor([reward], dtype=torch.float32)
        term, trunc = bool(terminated), bool(truncated)
        out["terminated"] = torch.tensor([term])
        out["truncated"] = torch.tensor([trunc])
        out["done"] = torch.tensor([term or trunc])
        # every value is a tensor of its spec's shape and dtype (the tests check the specs), so
        # the constructor's per-key checks are skipped, as GymEnv does once it has validated
        return TensorDict._new_unsafe(out, batch_size=torch.Size([]))

    def _set_seed(self, seed: int | None) -> None:
        # as GymEnv: reset with the seed; later resets continue the env's seeded stream
        self.reset(seed=seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._env.close()
        super().close(raise_if_closed=raise_if_closed)
