"""Estimator policies: TensorDict modules that write the ``action`` (a state estimate, (12,)).

A policy by registry name (:mod:`optistate_env.estimators`), :func:`make_policy`:

- the env's own filter (``optistate_kf`` by default; a collection's ``estimator=`` names
  another): its estimate (``kf_state`` → ``action``, :func:`kf_policy`);
- ``truth``: the ground truth (``true_state`` from the env's info → ``action``,
  :func:`truth_policy`); reads the truth, so it is a reference, not an estimator;
- ``gru``: a GRU checkpoint (:func:`learned_policy`): ``sensor_window`` [+ ``depth_latent``] →
  ``action`` (x̄) and ``mu``.

With TorchRL envs made by :func:`optistate_env.envs.torchrl.make_torchrl_env`, ``true_state``
is in the root tensordict next to the observation it belongs to.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase

from optistate_env import estimators
from optistate_env.learning.policy import load_policy

__all__ = [
    "POLICY_NAMES",
    "PassThrough",
    "kf_policy",
    "learned_policy",
    "make_policy",
    "truth_policy",
]

# The registry names a collection can be driven by with the env's default filter (another
# filter's collection, estimator=NAME, takes NAME instead of optistate_kf).
POLICY_NAMES = ("optistate_kf", "truth", "gru")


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


def truth_policy() -> PassThrough:
    """``action = true_state`` (needs the ``true_state`` info key in the tensordict)."""
    return PassThrough("true_state")


def learned_policy(checkpoint: str, base: str = "optistate_kf") -> TensorDictModule:
    """The GRU of a checkpoint as a policy (:func:`~optistate_env.learning.policy.load_policy`)
    on the windows of an env whose estimator is ``base`` (a checkpoint trained over another base
    filter is refused with the reason)."""
    return load_policy(checkpoint, base)


def make_policy(
    name: str, checkpoint: str | None = None, base: str = "optistate_kf"
) -> TensorDictModule:
    """A policy by registry name: ``base`` (the env's estimator: its estimate), ``truth`` or
    ``gru`` (with ``checkpoint``; its windows hold ``base``'s x̂).

    Raises:
        ValueError: an unknown or renamed name (listing the registry), another registered
            estimator than the env's, ``gru`` without a checkpoint or with one trained over
            another base filter than ``base``.
    """
    try:
        estimators.check_names([name])
    except ValueError as e:
        raise ValueError(f"policy: {e}") from None
    if name == "gru":
        if not checkpoint:
            raise ValueError("policy 'gru': expected a checkpoint path (checkpoint=PATH)")
        return learned_policy(checkpoint, base)
    name = estimators.canonical(name)
    if name == estimators.canonical(base):  # the env's own filter: its kf_state
        return kf_policy()
    if name == "optistate_kf":
        raise ValueError(
            f"policy 'optistate_kf': the collection's env runs {base!r} (estimator=), whose "
            f"estimate is kf_state: use policy={base!r}, or the env's default estimator"
        )
    if name not in POLICY_NAMES:
        raise ValueError(
            f"policy: expected {base!r} (the env's filter), 'truth' or 'gru', got {name!r} (a "
            f"collection's env runs {base!r}: estimator= names another; other estimators are "
            "scored by evaluate and closed-loop)"
        )
    return kf_policy() if name == "optistate_kf" else truth_policy()
