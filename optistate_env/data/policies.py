"""Estimator policies: TensorDict modules that write the ``action`` (a state estimate, (12,)).

- :func:`kf_policy`: pass the OptiState KF's estimate through (``kf_state`` → ``action``);
- :func:`oracle_policy`: the ground truth (``true_state`` from the env's info → ``action``);
  reads the truth, so it is a reference, not an estimator;
- :func:`learned_policy`: a learned estimator from a checkpoint (the learning stage fills it).

With TorchRL envs made by :func:`optistate_env.envs.torchrl.make_torchrl_env`, ``true_state``
is in the root tensordict next to the observation it belongs to.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

__all__ = ["POLICIES", "kf_policy", "learned_policy", "make_policy", "oracle_policy"]


class _AsAction(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.to(torch.float32)


def kf_policy() -> TensorDictModule:
    """``action = kf_state``."""
    return TensorDictModule(_AsAction(), in_keys=["kf_state"], out_keys=["action"])


def oracle_policy() -> TensorDictModule:
    """``action = true_state`` (needs the ``true_state`` info key in the tensordict)."""
    return TensorDictModule(_AsAction(), in_keys=["true_state"], out_keys=["action"])


def learned_policy(checkpoint: str) -> TensorDictModule:
    """The learned estimator of a GRU checkpoint as a policy (learning stage)."""
    try:
        from optistate_env.learning.policy import load_policy
    except ImportError as e:
        raise ValueError(
            "the learned estimator is not available in this version (it arrives with the "
            "learning stage)"
        ) from e
    return load_policy(checkpoint)


POLICIES = {"kf": kf_policy, "oracle": oracle_policy}


def make_policy(name: str, checkpoint: str | None = None) -> TensorDictModule:
    """A policy by name: ``kf``, ``oracle`` or ``learned`` (with ``checkpoint``)."""
    if name == "learned":
        if not checkpoint:
            raise ValueError("policy 'learned': expected a checkpoint path")
        return learned_policy(checkpoint)
    if name not in POLICIES:
        raise ValueError(f"policy: expected one of {[*POLICIES, 'learned']}, got {name!r}")
    return POLICIES[name]()
