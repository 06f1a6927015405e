"""The environments as TorchRL envs: ``GymEnv`` with an info reader that knows every ``info`` key.

>>> from optistate_env.envs.torchrl import make_torchrl_env
>>> env = make_torchrl_env("OptiState/Estimation-v0", terrain="flat")
>>> td = env.rollout(10)      # td["true_state"], td["next", "true_state"], ...
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["INFO_SPECS", "info_reader", "make_torchrl_env"]

# info key -> (shape, dtype). Reward terms are added from REWARD_TERMS.
INFO_SPECS: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    "true_state": ((12,), torch.float64),
    "kf_state": ((12,), torch.float64),
    "baseline_state": ((12,), torch.float64),
    "command": ((3,), torch.float64),
    "time": ((), torch.float64),
    "rejected_measurements": ((), torch.int64),
    "mpc_fallbacks": ((), torch.int64),
    "action_fallbacks": ((), torch.int64),
    "depth_frame": ((), torch.int64),
    "depth_new": ((), torch.bool),
    "fell": ((), torch.bool),
}


def _all_specs() -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    from optistate_env.envs.base import REWARD_TERMS

    return INFO_SPECS | {name: ((), torch.float64) for name in REWARD_TERMS}


def _is_numpy(v: Any) -> bool:
    return isinstance(v, (np.ndarray, np.generic))


def info_reader(keys: list[str] | None = None):
    """A TorchRL info-dict reader for ``keys`` (default: all) with exact specs."""
    from torchrl.data import Unbounded
    from torchrl.envs.gym_like import default_info_dict_reader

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
    from torchrl.envs import GymEnv

    import optistate_env  # noqa: F401  (registers the ids)

    env = GymEnv(env_id, **kwargs)
    return env.set_info_dict_reader(info_reader(info_keys))
