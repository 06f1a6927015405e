"""The per-column normalisation formula shared by the data loaders and the GRU (torch only).

Below both :mod:`optistate_env.data` and :mod:`optistate_env.learning`, so that the learned
estimator does not import the data wing.
"""

from __future__ import annotations

import torch

__all__ = ["SCALE_FLOOR", "SHIFT_SCALE_KINDS", "shift_scale"]

SCALE_FLOOR = 1e-8  # a scale at or below this (a constant column) is replaced by 1
SHIFT_SCALE_KINDS = ("standard", "minmax")


def shift_scale(x: torch.Tensor, kind: str = "standard") -> tuple[torch.Tensor, torch.Tensor]:
    """Per-column ``(shift, scale)`` over the rows of ``x`` (n, ...), both float64 of shape
    ``x.shape[1:]``, so that ``(x − shift) / scale`` is normalised:

    - ``standard``: the mean and the sample standard deviation (divisor n − 1; 0 for n = 1);
    - ``minmax``: the minimum and max − min (to [0, 1], the paper's normalisation).

    A scale ≤ :data:`SCALE_FLOOR` (a constant column) is replaced by 1, so that column normalises
    to 0 instead of inf or NaN. The one formula of the project: the GRU's
    :class:`~optistate_env.learning.gru.Normaliser` and
    :func:`~optistate_env.data.loaders.column_stats` both use it.
    """
    if kind not in SHIFT_SCALE_KINDS:
        raise ValueError(f"kind: expected one of {SHIFT_SCALE_KINDS}, got {kind!r}")
    if x.ndim < 1 or x.shape[0] == 0:
        raise ValueError(f"x: expected at least one row (n, ...), got shape {tuple(x.shape)}")
    x = x.to(torch.float64)
    if kind == "minmax":
        lo, hi = x.min(0).values, x.max(0).values
        shift, scale = lo, hi - lo
    else:
        shift = x.mean(0)
        scale = x.std(0) if x.shape[0] > 1 else torch.zeros_like(shift)
    scale = torch.where(scale > SCALE_FLOOR, scale, torch.ones_like(scale))
    return shift, scale
