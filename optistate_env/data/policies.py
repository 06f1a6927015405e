"""Estimator policies: TensorDict modules that write the ``action`` (a state estimate, (12,)).

- :func:`kf_policy`: pass the OptiState KF's estimate through (``kf_state`` → ``action``);
- :func:`oracle_policy`: the ground truth (``true_state`` from the env's info → ``action``);
  reads the truth, so it is a reference, not an estimator;
- :func:`learned_policy`: the GRU estimator of a checkpoint (:mod:`optistate_env.learning.policy`).

With TorchRL envs made by :func:`optistate_env.envs.torchrl.make_torchrl_env`, ``true_state``
is in the root tensordict next to the observation it belongs to.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase

__all__ = ["POLICIES", "PassThrough", "kf_policy", "learned_policy", "make_policy", "oracle_policy"]


class PassThrough(TensorDictModuleBase):
    """``action = td[key]`` as float32: a TensorDict module without ``TensorDictModule``'s
    per-call machinery (about 0.2 ms a call, as much as a tenth of the env's step)."""

    def __init__(self, key: str) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [key], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("action", tensordict.get(self.in_keys[0]).to(torch.float32))


def kf_policy() -> PassThrough:
    """``action = kf_state``."""
    return PassThrough("kf_state")


def oracle_policy() -> PassThrough:
    """``action = true_state`` (needs the ``true_state`` info key in the tensordict)."""
    return PassThrough("true_state")


def learned_policy(checkpoint: str) -> TensorDictModule:
    """The learned estimator of a GRU checkpoint as a policy."""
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
