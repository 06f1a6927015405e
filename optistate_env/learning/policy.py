"""The trained GRU as an estimator policy (TensorDict module) and as a NumPy helper.

>>> from optistate_env.learning.policy import load_policy
>>> policy = load_policy("runs/train_gru/checkpoints/best.pt")
>>> env = make_torchrl_env("OptiState/ClosedLoop-v0", terrain="rough")
>>> td = env.rollout(200, policy)      # td["action"] = x̄, td["mu"] = μ

The module reads the env observation ``sensor_window`` (N, 58) (and ``depth_latent`` (N, D) for
the vision variants) with any leading batch dimensions and writes ``action`` (12,) float32 = x̄
and ``mu`` (12,) float32 = μ (the predicted |x̄ − x|).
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

__all__ = ["LearnedEstimator", "load_policy"]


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

    def __init__(self, model: GRUEstimator) -> None:
        self.model = model.eval()
        self.config = model.cfg
        self._net = _WindowNet(self.model)

    @classmethod
    def load(cls, checkpoint: str | Path | dict[str, Any]) -> LearnedEstimator:
        return cls(load_model(checkpoint))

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


def load_policy(checkpoint: str | Path) -> TensorDictModule:
    """The GRU of ``checkpoint`` as a policy: ``sensor_window`` [+ ``depth_latent``] →
    ``action`` (x̄) and ``mu`` (μ). Refuses invalid checkpoints (``ValueError``)."""
    return LearnedEstimator.load(checkpoint).policy()
