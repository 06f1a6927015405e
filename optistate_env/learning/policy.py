"""The trained GRU as an estimator policy (TensorDict module) and as a NumPy helper.

>>> from optistate_env.learning.policy import load_policy
>>> policy = load_policy("runs/train_gru/checkpoints/best.pt")
>>> env = make_torchrl_env("OptiState/ClosedLoop-v0", terrain="rough")
>>> td = env.rollout(200, policy)      # td["action"] = x̄, td["mu"] = μ

The module reads the env observation ``sensor_window`` (N, 58) (and ``depth_latent`` (N, D) for
the vision variants) with any leading batch dimensions and writes ``action`` (12,) float32 = x̄
and ``mu`` (12,) float32 = μ (the predicted |x̄ − x|).

**The base filter.** A model reads windows whose first 12 columns are one estimator's x̂, the
``base`` it was trained over (``model.base``, recorded in its checkpoint's model config). The
caller says which estimator made the windows it will give (``base=``: ``optistate_kf``, the
env's default filter and what datasets store, unless told otherwise; for an env,
``env.unwrapped.estimator_name``); a model of another base is refused with the reason. A
``no_kf`` model reads no x̂ and takes windows of any base.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from optistate_env.learning.checkpoint import load_model
from optistate_env.learning.gru import GRUEstimator, GRUStreamer

__all__ = ["DEFAULT_BASE", "LearnedEstimator", "check_base_matches", "load_policy"]

DEFAULT_BASE = "optistate_kf"  # the env's default filter: the x̂ of datasets' stored windows


def check_base_matches(model: GRUEstimator, base: str, where: str = "GRU checkpoint") -> None:
    """Refuse (``ValueError`` with the reason) windows of estimator ``base`` for a model trained
    over another base filter; a ``no_kf`` model (no x̂ input) takes any."""
    cfg = model.cfg
    if cfg.uses_kf and cfg.base != base:
        raise ValueError(
            f"{where}: trained over the base filter {cfg.base!r} (model.base: its windows' x̂ "
            f"columns are that estimator's), but the windows here come from {base!r}: build the "
            f"env with estimator={cfg.base!r} and pass base={cfg.base!r}, replay the base on a "
            "dataset (optistate_env.data.rebase.with_base), or use the estimator 'gru', which "
            "runs its own base filter"
        )


class _WindowNet(nn.Module):
    """(…, N, 58) [, (…, N, D)] → x̄ (…, 12), μ (…, 12), float32."""

    def __init__(self, model: GRUEstimator) -> None:
        super().__init__()
        self.model = model
        self.window = model.cfg.window

    def forward(
        self, window: torch.Tensor, latent: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if window.ndim < 2 or window.shape[-2] != self.window:
            raise ValueError(
                f"sensor_window: expected (..., {self.window}, 58) (the model's window), got "
                f"{tuple(window.shape)}"
            )
        lead = window.shape[:-2]
        w = window.reshape(-1, *window.shape[-2:])
        lat = None if latent is None else latent.reshape(-1, *latent.shape[-2:])
        with torch.no_grad():
            xbar, mu = self.model(w, lat)
        return xbar.reshape(*lead, 12).float(), mu.reshape(*lead, 12).float()


class LearnedEstimator:
    """A loaded GRU checkpoint: :meth:`estimate` (NumPy), :meth:`policy` (TensorDict module),
    :meth:`streamer` (one tick per call)."""

    def __init__(self, model: GRUEstimator, base: str = DEFAULT_BASE, where: str = "") -> None:
        check_base_matches(model, base, where or "GRU model")
        self.model = model.eval()
        self.config = model.cfg
        self.base = model.cfg.base  # the estimator whose x̂ the windows must hold
        self._net = _WindowNet(self.model)

    @classmethod
    def load(
        cls, checkpoint: str | Path | dict[str, Any], base: str = DEFAULT_BASE
    ) -> LearnedEstimator:
        """The model of ``checkpoint``, for windows whose x̂ is estimator ``base``'s (refused,
        with the reason, where the checkpoint was trained over another base filter)."""
        where = "GRU checkpoint" if isinstance(checkpoint, dict) else f"GRU checkpoint {checkpoint}"
        return cls(load_model(checkpoint), base, where)

    def estimate(
        self, window: np.ndarray, latent: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x̄, μ) as float64 arrays (…, 12) from a window (…, N, 58) [and latents (…, N, D)]."""
        w = torch.as_tensor(np.asarray(window, dtype=np.float32))
        lat = None if latent is None else torch.as_tensor(np.asarray(latent, dtype=np.float32))
        if self.config.uses_vision and lat is None:
            raise ValueError(
                f"variant {self.config.variant!r} needs the depth latents (..., N, "
                f"{self.config.latent_dim}) of the window"
            )
        with torch.inference_mode():  # NumPy out: no tensor escapes
            xbar, mu = self._net(w, lat if self.config.uses_vision else None)
        return xbar.numpy().astype(np.float64), mu.numpy().astype(np.float64)

    def policy(self) -> TensorDictModule:
        in_keys = ["sensor_window"] + (["depth_latent"] if self.config.uses_vision else [])
        return TensorDictModule(self._net, in_keys=in_keys, out_keys=["action", "mu"])

    def streamer(self, mode: str = "window") -> GRUStreamer:
        return GRUStreamer(self.model, mode)


def load_policy(checkpoint: str | Path, base: str = DEFAULT_BASE) -> TensorDictModule:
    """The GRU of ``checkpoint`` as a policy: ``sensor_window`` [+ ``depth_latent``] →
    ``action`` (x̄) and ``mu`` (μ), for an env whose estimator is ``base`` (the default
    ``optistate_kf``: ``env.unwrapped.estimator_name`` names another). Refuses invalid
    checkpoints and one trained over another base filter (``ValueError``)."""
    return LearnedEstimator.load(checkpoint, base).policy()
