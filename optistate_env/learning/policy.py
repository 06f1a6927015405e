"""The trained GRU as an estimator policy (TensorDict module) and as a NumPy helper.

>>> from optistate_env.learning.policy import load_policy
>>> policy = load_policy("runs/train_gru/checkpoints/best.pt")
>>> env = make_torchrl_env("OptiState/ClosedLoop-v0", terrain="rough")
>>> td = env.rollout(200, policy)      # td["action"] = x̄, td["mu"] = μ

The module reads the env observation ``sensor_window`` (N, 58) (and ``depth_latent`` (N, D) for
the vision variants; ``kf_cov`` (12,) where the checkpoint has a μ calibration,
:mod:`~optistate_env.learning.calibration`) with any leading batch dimensions and writes
``action`` (12,) float32 = x̄ and ``mu`` (12,) float32 = μ (the predicted |x̄ − x|).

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

from optistate_env.learning.calibration import calibrated_mu, check_mu_calibration
from optistate_env.learning.checkpoint import load_checkpoint, load_model
from optistate_env.learning.gru import GRUEstimator, GRUStreamer

__all__ = ["DEFAULT_BASE", "LearnedEstimator", "check_base_matches", "load_policy"]

_SIGMA_FLOOR = 1e-6  # as the calibration's (learning/calibration.py)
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


class _PolicyNet(nn.Module):
    """:class:`_WindowNet` with the checkpoint's μ calibration (inputs in the policy's key
    order: window, [latent], [kf_cov])."""

    def __init__(self, net: _WindowNet, vision: bool, cal: dict[str, Any] | None) -> None:
        super().__init__()
        self.net, self.vision = net, vision
        self.cal = None
        if cal is not None:
            self.cal = (torch.tensor(cal["a"], dtype=torch.float32),
                        torch.tensor(cal["b"], dtype=torch.float32))  # fmt: skip

    def forward(self, window: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, ...]:
        latent = rest[0] if self.vision else None
        xbar, mu = self.net(window, latent)
        if self.cal is not None:
            sigma = torch.sqrt(rest[-1].float().clamp_min(0.0)).clamp_min(_SIGMA_FLOOR)
            mu = self.cal[0] * mu + self.cal[1] * sigma
        return xbar, mu


class LearnedEstimator:
    """A loaded GRU checkpoint: :meth:`estimate` (NumPy), :meth:`policy` (TensorDict module),
    :meth:`streamer` (one tick per call). ``mu_calibration``: the checkpoint's
    (:mod:`~optistate_env.learning.calibration`; None: μ as the network gives it), applied by
    :meth:`calibrate`."""

    def __init__(
        self,
        model: GRUEstimator,
        base: str = DEFAULT_BASE,
        where: str = "",
        mu_calibration: dict[str, Any] | None = None,
    ) -> None:
        check_base_matches(model, base, where or "GRU model")
        if mu_calibration is not None:
            check_mu_calibration(mu_calibration, f"{where or 'GRU model'}: mu_calibration")
        self.mu_calibration = mu_calibration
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
        doc = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
        return cls(load_model(doc), base, where, doc.get("mu_calibration"))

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

    def calibrate(self, mu: np.ndarray, base_var: np.ndarray) -> np.ndarray:
        """The reported μ (…, 12): the checkpoint's calibration of the network's ``mu`` with the
        base filter's variances ``base_var`` (…, 12) (the diagonal of its P); ``mu`` itself
        where the checkpoint has none (trained before the trainer fitted one)."""
        if self.mu_calibration is None:
            return np.asarray(mu, dtype=np.float64)
        return calibrated_mu(self.mu_calibration, mu, base_var)

    def policy(self) -> TensorDictModule:
        """The model as a TensorDict module: ``sensor_window`` [+ ``depth_latent``] [+
        ``kf_cov``, where the checkpoint has a μ calibration] → ``action`` (x̄) and ``mu`` (the
        reported μ, as :meth:`calibrate` gives it)."""
        vision = self.config.uses_vision
        in_keys = ["sensor_window"] + (["depth_latent"] if vision else [])
        if self.mu_calibration is not None:
            in_keys.append("kf_cov")
        net = _PolicyNet(self._net, vision, self.mu_calibration)
        return TensorDictModule(net, in_keys=in_keys, out_keys=["action", "mu"])

    def streamer(self, mode: str = "window") -> GRUStreamer:
        return GRUStreamer(self.model, mode)


def load_policy(checkpoint: str | Path, base: str = DEFAULT_BASE) -> TensorDictModule:
    """The GRU of ``checkpoint`` as a policy: ``sensor_window`` [+ ``depth_latent``] [+
    ``kf_cov``, where it has a μ calibration] → ``action`` (x̄) and ``mu`` (μ), for an env
    whose estimator is ``base`` (the default ``optistate_kf``: ``env.unwrapped.estimator_name``
    names another). Refuses invalid
    checkpoints and one trained over another base filter (``ValueError``)."""
    return LearnedEstimator.load(checkpoint, base).policy()
