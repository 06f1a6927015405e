"""The OptiState GRU estimator (paper §II-E): N ticks → the corrected state and its error.

Inputs per tick (the *input layout*, recorded by column name in every checkpoint), in order:

==========  ===  =============================================  =====================
 group       n    columns                                        variants
==========  ===  =============================================  =====================
 kf_state    12   x̂ (the base filter's estimate, ``base``)       full, no_vision
 latent      128  L (ViT depth latent of the latest frame)       full, no_kf
 foot_pos    12   p (body frame)                                 all
 foot_vel    12   ṗ (body frame)                                 all
 imu_accel   3    IMU linear acceleration a (body frame)         all
 imu_ang_…   3    IMU angular acceleration α (body frame)        all
 forces      12   MPC ground-reaction forces f (world frame)     all
 contact     4    reference contact c                            only with ``contact=True``
==========  ===  =============================================  =====================

Network: ``nn.GRU`` (``layers`` × ``hidden``, paper 4 × 128) over the normalised window from a zero
hidden state, then a head on the last step's output giving the normalised estimate ``y`` (12) and
the normalised error ``μ_n = softplus(·)`` (12, non-negative). ``mu_head``: ``"shared"`` (the
paper: one linear layer gives all 24 numbers) or ``"mlp"`` (a linear layer gives ``y``; ``μ_n``
comes from its own small MLP on the *detached* last output, so the μ loss cannot shape the GRU
and the estimate).

Outputs in physical units (DESIGN §3): ``x̄ = base + out_shift + out_scale · y`` and
``μ = out_scale · μ_n`` where ``base`` is x̂ at the window's last tick for the *residual*
components and 0 for the others. The target of a residual component is ``x − x̂`` (angle
differences wrapped to (−π, π]), so ``x̄`` keeps x̂'s unwrapped yaw convention; ``μ`` estimates
``|x̄ − x|`` per component because the loss trains ``μ_n`` on ``|y − t_n|`` (same scale).

``residual``: ``"none"`` (the paper: x̄ predicted outright), ``"yaw"`` (only θz as a residual on
x̂: the unwrapped yaw drifts over a trajectory, so an absolute yaw target leaves the training
range), ``"all"`` (x̄ = x̂ + Δ for every component), ``"auto"`` (``"yaw"`` when x̂ is an input,
else ``"none"``). ``relative_pose=True`` replaces the window's x̂ columns r_x, r_y, θz by their
offsets from the window's last tick, so the network sees no absolute horizontal position or
heading offset (needs ``residual="all"``); see ``docs/learning.md``.

Streaming (:class:`GRUStreamer`): ``mode="carry"`` carries one hidden state, one tick per call;
fed ticks k−N+1 … k from a zero state it returns exactly the windowed output at k.
``mode="window"`` keeps N staggered hidden states (one started at each of the last N ticks, one
GRU step of batch N per tick) and returns exactly the windowed output on the env's window at every
tick, including the episode start, where the env's window repeats the first row.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
from torch import nn

from optistate_env.conventions import FEATURE_NAMES, FEATURE_SLICES, STATE_NAMES
from optistate_env.learning.fast_gru import FAST_MAX_BATCH, FastGRU
from optistate_env.normalisation import shift_scale

__all__ = [
    "MU_HEADS",
    "NORMALISERS",
    "RESIDUALS",
    "VARIANTS",
    "GRUConfig",
    "GRUEstimator",
    "GRUStreamer",
    "Normaliser",
    "fit_normaliser",
    "input_layout",
    "residual_mask",
    "targets",
    "wrap_angle_t",
]

VARIANTS = ("full", "no_kf", "no_vision")
MU_HEADS = ("shared", "mlp")
RESIDUALS = ("auto", "none", "yaw", "all")
NORMALISERS = ("minmax", "standard")
N_STATE = 12
_YAW = STATE_NAMES.index("theta_z")
_RX, _RY = STATE_NAMES.index("r_x"), STATE_NAMES.index("r_y")
_ANGLES = slice(0, 3)
_SENSOR_GROUPS = ("foot_pos", "foot_vel", "imu_accel", "imu_ang_accel", "forces")


def wrap_angle_t(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to (−π, π] (torch)."""
    return math.pi - torch.remainder(math.pi - a, 2 * math.pi)


@dataclass(frozen=True)
class GRUConfig:
    """Architecture and input layout (everything a checkpoint needs to rebuild the network).

    Args:
        variant: ``full`` (x̂ and L), ``no_kf`` (without x̂), ``no_vision`` (without L).
        window: N ticks per window (paper 10).
        hidden / layers: GRU size (paper 128 × 4).
        latent_dim: D of the depth latent (vision variants).
        contact: also feed the reference contact (4 columns).
        residual: ``auto`` | ``none`` | ``yaw`` | ``all`` (module docstring).
        relative_pose: x̂'s r_x, r_y, θz as offsets from the window's last tick (needs
            ``residual="all"``).
        normaliser: ``minmax`` (to [0, 1], the paper) or ``standard`` (zero mean, unit std).
        dropout: between GRU layers.
        mu_head: ``shared`` (the paper: one linear head for x̄ and μ) or ``mlp`` (μ from its own
            MLP of ``mu_hidden`` units on the detached GRU output).
        mu_hidden: width of the ``mlp`` μ head.
        base: the registered estimator whose estimate x̂ fills the window's first 12 columns
            (``optistate_kf``, the env's filter and what datasets store, by default;
            ``linear_kf``, ``inekf`` or a plugin: the trainer replays it on the dataset's
            recorded inputs). Windows from another estimator are refused where the model is
            used (:class:`~optistate_env.learning.policy.LearnedEstimator`).
    """

    variant: str = "full"
    window: int = 10
    hidden: int = 128
    layers: int = 4
    latent_dim: int = 128
    contact: bool = False
    residual: str = "auto"
    relative_pose: bool = False
    normaliser: str = "minmax"
    dropout: float = 0.0
    mu_head: str = "shared"
    mu_hidden: int = 64
    base: str = "optistate_kf"

    def __post_init__(self) -> None:
        if not isinstance(self.base, str) or not self.base:
            raise ValueError(f"model.base: expected an estimator name, got {self.base!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"model.variant: expected one of {VARIANTS}, got {self.variant!r}")
        if self.residual not in RESIDUALS:
            raise ValueError(f"model.residual: expected one of {RESIDUALS}, got {self.residual!r}")
        if self.normaliser not in NORMALISERS:
            raise ValueError(
                f"model.normaliser: expected one of {NORMALISERS}, got {self.normaliser!r}"
            )
        if self.mu_head not in MU_HEADS:
            raise ValueError(f"model.mu_head: expected one of {MU_HEADS}, got {self.mu_head!r}")
        for name in ("window", "hidden", "layers", "latent_dim", "mu_hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"model.{name}: expected a positive int, got {v!r}")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"model.dropout: expected a number in [0, 1), got {self.dropout!r}")
        if not self.uses_kf and self.residual in ("yaw", "all"):
            raise ValueError(
                f"model.residual={self.residual!r} adds to x̂, but variant 'no_kf' has no x̂: "
                "use residual=none (or auto)"
            )
        if self.relative_pose and self.resolved_residual != "all":
            raise ValueError(
                "model.relative_pose needs model.residual=all (without absolute r_x, r_y, θz "
                "inputs those components can only be predicted as corrections of x̂)"
            )

    @property
    def uses_kf(self) -> bool:
        return self.variant != "no_kf"

    @property
    def uses_vision(self) -> bool:
        return self.variant != "no_vision"

    @property
    def resolved_residual(self) -> str:
        if self.residual == "auto":
            return "yaw" if self.uses_kf else "none"
        return self.residual

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GRUConfig:
        """Build from a mapping; unknown keys are refused (a config of another version). Keys
        added later (``mu_head``, ``mu_hidden``, ``base``) take their defaults, which rebuild the
        network of a checkpoint saved before them (and its base: every earlier model was trained
        on the stored rows of the OptiState KF)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(
                f"model config: unknown key(s) {unknown}: expected some of {sorted(names)}"
            )
        return cls(**dict(d))


def input_layout(cfg: GRUConfig) -> tuple[list[str], list[int]]:
    """(column names, indices into the 58 feature columns) of the non-latent inputs, then the
    latent names appended to the names (``latent_0`` …) for vision variants. Order: x̂, L, p, ṗ,
    a, α, f, (c), as the paper's equation (2)."""
    groups = (["kf_state"] if cfg.uses_kf else []) + list(_SENSOR_GROUPS)
    if cfg.contact:
        groups.append("contact")
    idx: list[int] = []
    for g in groups:
        s = FEATURE_SLICES[g]
        idx += list(range(s.start, s.stop))
    names = [FEATURE_NAMES[i] for i in idx]
    if cfg.uses_vision:
        k = 12 if cfg.uses_kf else 0  # latents right after x̂ (paper order)
        names = names[:k] + [f"latent_{i}" for i in range(cfg.latent_dim)] + names[k:]
    return names, idx


def residual_mask(cfg: GRUConfig) -> torch.Tensor:
    """(12,) bool: components predicted as residuals on x̂."""
    m = torch.zeros(N_STATE, dtype=torch.bool)
    r = cfg.resolved_residual
    if r == "all":
        m[:] = True
    elif r == "yaw":
        m[_YAW] = True
    return m


def assemble_inputs(
    cfg: GRUConfig, features: torch.Tensor, latents: torch.Tensor | None
) -> torch.Tensor:
    """Raw (un-normalised) inputs (..., N, D_in) in the layout of :func:`input_layout`.

    Args:
        features: (..., N, 58) feature rows, oldest first.
        latents: (..., N, latent_dim) for vision variants, else ignored.
    """
    if features.shape[-1] != len(FEATURE_NAMES):
        raise ValueError(
            f"features: expected (..., N, {len(FEATURE_NAMES)}), got {tuple(features.shape)}"
        )
    _, idx = input_layout(cfg)
    feats = features[..., idx].to(torch.float32)
    if cfg.uses_kf and cfg.relative_pose:
        feats = feats.clone()
        for j in (_RX, _RY, _YAW):  # x̂ occupies the first 12 selected columns
            feats[..., j] = feats[..., j] - feats[..., -1:, j]
    if not cfg.uses_vision:
        return feats
    if latents is None:
        raise ValueError(
            f"variant {cfg.variant!r} needs depth latents (..., N, {cfg.latent_dim}): encode the "
            "dataset first (optistate encode), or give the env an encoder"
        )
    if latents.shape[-1] != cfg.latent_dim or latents.shape[:-1] != features.shape[:-1]:
        raise ValueError(
            f"latents: expected {(*features.shape[:-1], cfg.latent_dim)}, "
            f"got {tuple(latents.shape)}"
        )
    lat = latents.to(torch.float32)
    k = 12 if cfg.uses_kf else 0
    return torch.cat([feats[..., :k], lat, feats[..., k:]], dim=-1)


def targets(cfg: GRUConfig, features_last: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Raw regression targets (..., 12): ``x − x̂`` (angles wrapped) for residual components,
    ``x`` for the others. ``features_last`` is the window's last feature row (..., 58)."""
    t = truth.to(torch.float32).clone()
    m = residual_mask(cfg)
    if m.any():
        xhat = features_last[..., :N_STATE].to(torch.float32)
        d = t - xhat
        d[..., _ANGLES] = wrap_angle_t(d[..., _ANGLES])
        t = torch.where(m, d, t)
    return t


@dataclass
class Normaliser:
    """Affine input and output normalisation: ``u_n = (u − in_shift) / in_scale``,
    ``t_n = (t − out_shift) / out_scale``. ``kind`` minmax: shift = min, scale = max − min (the
    paper's [0, 1]); standard: mean and std. Fitted on the training split only
    (:func:`fit_normaliser`); ``fitted_on`` records the dataset and trajectory ids."""

    kind: str
    in_shift: torch.Tensor
    in_scale: torch.Tensor
    out_shift: torch.Tensor
    out_scale: torch.Tensor
    fitted_on: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "in_shift": self.in_shift.clone(),
            "in_scale": self.in_scale.clone(),
            "out_shift": self.out_shift.clone(),
            "out_scale": self.out_scale.clone(),
            "fitted_on": dict(self.fitted_on),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normaliser:
        return cls(
            **{
                k: d[k]
                for k in ("kind", "in_shift", "in_scale", "out_shift", "out_scale", "fitted_on")
            }
        )

    def equals(self, other: Normaliser) -> bool:
        return self.kind == other.kind and all(
            torch.equal(getattr(self, k), getattr(other, k))
            for k in ("in_shift", "in_scale", "out_shift", "out_scale")
        )


def _shift_scale(x: torch.Tensor, kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    # the data loaders' formula (one home: optistate_env.normalisation.shift_scale), float32
    shift, scale = shift_scale(x, kind)
    return shift.to(torch.float32), scale.to(torch.float32)


def fit_normaliser(
    cfg: GRUConfig,
    features: torch.Tensor,
    truth: torch.Tensor,
    latents: torch.Tensor | None = None,
    traj_id: torch.Tensor | None = None,
    fitted_on: dict[str, Any] | None = None,
) -> Normaliser:
    """Fit on per-tick rows of the **training split only** (the caller selects them).

    Args:
        features: (n, 58) tick features; truth: (n, 12); latents: (n, D) for vision variants.
        traj_id: (n,) trajectory of each row (needed with ``relative_pose``: the offsets
            x̂_{k−j} − x̂_k, j < N, are taken within a trajectory).
    """
    if features.ndim != 2 or truth.shape != (features.shape[0], N_STATE):
        raise ValueError(
            f"fit_normaliser: expected features (n, 58) and truth (n, 12), got "
            f"{tuple(features.shape)} and {tuple(truth.shape)}"
        )
    if features.shape[0] < 2:
        raise ValueError("fit_normaliser: need at least 2 training rows")
    f = features.to(torch.float32)
    plain = GRUConfig(**{**cfg.to_dict(), "relative_pose": False, "residual": "none"})
    u = assemble_inputs(plain, f[:, None, :], None if latents is None else latents[:, None, :])
    in_shift, in_scale = _shift_scale(u[:, 0], cfg.normaliser)
    if cfg.relative_pose:
        if traj_id is None:
            raise ValueError("fit_normaliser: relative_pose needs traj_id")
        for j in (_RX, _RY, _YAW):  # x̂ is the first block of the layout
            col, offs = f[:, j], [torch.zeros(1)]
            for lag in range(1, cfg.window):
                same = traj_id[:-lag] == traj_id[lag:]
                offs.append((col[:-lag] - col[lag:])[same])
            in_shift[j], in_scale[j] = (
                v[0] for v in _shift_scale(torch.cat(offs)[:, None], cfg.normaliser)
            )
    t = targets(cfg, features, truth)
    out_shift, out_scale = _shift_scale(t, cfg.normaliser)
    return Normaliser(cfg.normaliser, in_shift, in_scale, out_shift, out_scale, fitted_on or {})


class GRUEstimator(nn.Module):
    """The GRU δ of the paper, with its normaliser inside (inputs and outputs in physical units).

    ``forward(features (B, N, 58), latents (B, N, D) | None) -> (x̄ (B, 12), μ (B, 12))``.
    """

    def __init__(self, cfg: GRUConfig, norm: Normaliser) -> None:
        super().__init__()
        names, _ = input_layout(cfg)
        if norm.in_shift.shape != (len(names),) or norm.out_shift.shape != (N_STATE,):
            raise ValueError(
                f"normaliser: expected input statistics of shape ({len(names)},) and output "
                f"({N_STATE},), got {tuple(norm.in_shift.shape)} and {tuple(norm.out_shift.shape)}"
            )
        if norm.kind != cfg.normaliser:
            raise ValueError(
                f"normaliser kind {norm.kind!r} != model.normaliser {cfg.normaliser!r}"
            )
        self.cfg = cfg
        self.norm_meta = dict(norm.fitted_on)
        self.input_names = names
        self.gru = nn.GRU(
            len(names),
            cfg.hidden,
            cfg.layers,
            batch_first=True,
            dropout=float(cfg.dropout) if cfg.layers > 1 else 0.0,
        )
        if cfg.mu_head == "shared":
            self.head = nn.Linear(cfg.hidden, 2 * N_STATE)
            self.mu_net = None
        else:
            self.head = nn.Linear(cfg.hidden, N_STATE)
            self.mu_net = nn.Sequential(
                nn.Linear(cfg.hidden, cfg.mu_hidden), nn.ELU(), nn.Linear(cfg.mu_hidden, N_STATE)
            )
        for k in ("in_shift", "in_scale", "out_shift", "out_scale"):
            self.register_buffer(k, getattr(norm, k).to(torch.float32).clone())
        self.register_buffer("res_mask", residual_mask(cfg))
        # inference without autograd at small batch runs the compiled core (fast_gru.py);
        # False: always nn.GRU
        self.fast_inference = True
        self._fast: FastGRU | None = None

    @torch.no_grad()
    def init_head(self, target_mean: torch.Tensor, gain: float = 0.01) -> None:
        """Start near the mean training target: small head weights, the estimate's bias at the
        normalised mean of the raw targets ``target_mean`` (12,) (for residual components: x̂
        plus the mean correction)."""
        self.head.weight.mul_(gain)
        self.head.bias.zero_()
        self.head.bias[:N_STATE] = self.normalise_targets(target_mean.to(torch.float32))

    @property
    def normaliser(self) -> Normaliser:
        return Normaliser(
            self.cfg.normaliser,
            self.in_shift,
            self.in_scale,
            self.out_shift,
            self.out_scale,
            self.norm_meta,
        )

    def normalise_inputs(
        self, features: torch.Tensor, latents: torch.Tensor | None
    ) -> torch.Tensor:
        u = assemble_inputs(self.cfg, features, latents)
        return (u - self.in_shift) / self.in_scale

    def _head(self, h_last: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(h_last)
        if self.mu_net is None:
            return out[..., :N_STATE], nn.functional.softplus(out[..., N_STATE:])
        return out, nn.functional.softplus(self.mu_net(h_last.detach()))

    def forward_normalised(
        self, features: torch.Tensor, latents: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(y, μ_n), both (B, 12), in normalised output units (for the loss)."""
        if features.ndim != 3:
            raise ValueError(f"features: expected (B, N, 58), got {tuple(features.shape)}")
        u = self.normalise_inputs(features, latents)
        if self.fast_inference and not torch.is_grad_enabled() and u.shape[0] <= FAST_MAX_BATCH:
            # inference at small batch: the compiled core (equal to nn.GRU, fast_gru.py)
            if self._fast is None or not self._fast.matches(self.gru):
                self._fast = FastGRU(self.gru)
            h_last = torch.from_numpy(self._fast.last_output(u.detach().cpu().numpy()))
            return self._head(h_last.to(u.dtype))
        out, _ = self.gru(u)
        return self._head(out[:, -1])

    def to_physical(
        self, y: torch.Tensor, mu_n: torch.Tensor, features_last: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x̄ and μ in physical units from normalised outputs and the window's last row."""
        base = torch.where(self.res_mask, features_last[..., :N_STATE].to(y.dtype), 0.0)
        return base + self.out_shift + self.out_scale * y, self.out_scale * mu_n

    def normalise_targets(self, t: torch.Tensor) -> torch.Tensor:
        return (t - self.out_shift) / self.out_scale

    def forward(
        self, features: torch.Tensor, latents: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        y, mu_n = self.forward_normalised(features, latents)
        return self.to_physical(y, mu_n, features[:, -1])


class GRUStreamer:
    """One tick per call for real-time use (see the module docstring for the two modes).

    ``step(row (58,), latent (D,) | None) -> (x̄ (12,), μ (12,))`` as float32 tensors.
    """

    def __init__(self, model: GRUEstimator, mode: str = "window") -> None:
        if mode not in ("carry", "window"):
            raise ValueError(f"streaming mode: expected 'carry' or 'window', got {mode!r}")
        if model.cfg.relative_pose and mode == "carry":
            raise ValueError(
                "mode 'carry' cannot stream a relative_pose model (its inputs are offsets from "
                "the window's last tick); use mode='window'"
            )
        self.model, self.mode = model, mode
        self.reset()

    def reset(self) -> None:
        cfg = self.model.cfg
        lanes = cfg.window if self.mode == "window" else 1
        self.h = torch.zeros(cfg.layers, lanes, cfg.hidden)
        self._ptr = 0
        self._started = False
        self._rows: list[torch.Tensor] = []  # the last N rows (relative_pose only)

    @torch.inference_mode()
    def _advance(self, u: torch.Tensor) -> torch.Tensor:
        """Feed one normalised input (D_in,) to every lane; the output of the lane that has now
        seen N inputs (carry: the single lane)."""
        m = self.model
        lanes = self.h.shape[1]
        if self.mode == "window":
            self.h[:, self._ptr] = 0.0  # this lane starts its window at this tick
        out, self.h = m.gru(u.expand(lanes, 1, -1), self.h)
        if self.mode == "carry":
            return out[0, -1]
        done = (self._ptr + 1) % lanes
        self._ptr = done
        return out[done, -1]

    @torch.inference_mode()
    def step(
        self, row: torch.Tensor, latent: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        m = self.model
        row = torch.as_tensor(row, dtype=torch.float32).reshape(1, 1, -1)
        lat = None if latent is None else torch.as_tensor(latent, dtype=torch.float32)
        lat = None if lat is None else lat.reshape(1, 1, -1)
        if m.cfg.relative_pose:
            return self._step_relative(row, lat)
        u = m.normalise_inputs(row, lat)[0, 0]
        if not self._started and self.mode == "window":
            for _ in range(m.cfg.window - 1):  # the env's window repeats the first row
                self._advance(u)
        self._started = True
        y, mu_n = m._head(self._advance(u))
        xbar, mu = m.to_physical(y, mu_n, row[0, 0])
        return xbar, mu

    def _step_relative(
        self, row: torch.Tensor, lat: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # offsets change with every new last tick: re-run the window (exact, N steps per tick)
        m = self.model
        n = m.cfg.window
        if not self._rows:
            self._rows = [(row, lat)] * n
        else:
            self._rows = [*self._rows[1:], (row, lat)]
        feats = torch.cat([r for r, _ in self._rows], dim=1)
        lats = None if lat is None else torch.cat([v for _, v in self._rows], dim=1)
        xbar, mu = m(feats, lats)
        return xbar[0], mu[0]
