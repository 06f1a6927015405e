"""A compiled inference path for the GRU estimator's recurrent core at small batch.

At batch 1 (a robot's case) ``nn.GRU`` on a CPU spends most of its time outside arithmetic:
the paper's 4 × 128 GRU over a window of 10 takes about 0.8 ms for 8 MFLOP. :class:`FastGRU`
evaluates the same equations (PyTorch's GRU, gates r, z, n)::

    r = σ(W_ir x + b_ir + W_hr h + b_hr),  z = σ(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)),  h' = (1 − z) ⊙ n + z ⊙ h

layer by layer: the input projections of all ticks as one BLAS product, the recurrence as a
compiled loop (numba) over a snapshot of the weights. It agrees with ``nn.GRU`` to float32
rounding (tests: 1e-5). :class:`~optistate_env.learning.gru.GRUEstimator` uses it for
inference (no autograd) at batch ≤ :data:`FAST_MAX_BATCH` and re-snapshots the weights when
they change; training and large batches use ``nn.GRU``.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import torch
from torch import nn

__all__ = ["FAST_MAX_BATCH", "FastGRU"]

FAST_MAX_BATCH = 8  # above this nn.GRU's batched kernels win


@nb.njit(cache=True)
def _recurrence(gi, w_hh_t, b_hh, out):  # pragma: no cover - compiled
    """One layer's recurrence from a zero state: ``gi`` (B, T, 3H) input projections (with
    ``b_ih``), ``w_hh_t`` (H, 3H), ``b_hh`` (3H,); writes the outputs (B, T, H) into ``out``."""
    n_b, n_t, g = gi.shape
    hid = g // 3
    h = np.zeros(hid, dtype=np.float32)
    gh = np.empty(g, dtype=np.float32)
    one = np.float32(1.0)
    for b in range(n_b):
        h[:] = 0.0
        for t in range(n_t):
            gh[:] = b_hh
            for i in range(hid):
                hi = h[i]
                for j in range(g):
                    gh[j] += hi * w_hh_t[i, j]
            for j in range(hid):  # gh holds the old h's projections: h[j] can be overwritten
                r = one / (one + np.exp(-(gi[b, t, j] + gh[j])))
                z = one / (one + np.exp(-(gi[b, t, hid + j] + gh[hid + j])))
                n = np.tanh(gi[b, t, 2 * hid + j] + r * gh[2 * hid + j])
                h[j] = n + z * (h[j] - n)
                out[b, t, j] = h[j]


class FastGRU:
    """The recurrent core of a unidirectional ``nn.GRU`` with biases, from a zero state.

    Args:
        gru: the module; its weights are copied (see :meth:`matches` to detect changes).
    """

    def __init__(self, gru: nn.GRU) -> None:
        if gru.bidirectional or not gru.bias or gru.proj_size or not gru.batch_first:
            raise ValueError("FastGRU: expected a unidirectional, batch-first GRU with biases")
        self.hidden = gru.hidden_size
        self._key = self.key_of(gru)
        self.layers = []
        for k in range(gru.num_layers):
            w_ih, w_hh, b_ih, b_hh = (
                getattr(gru, f"{n}_l{k}").detach().to(torch.float32).numpy()
                for n in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            self.layers.append(
                (np.ascontiguousarray(w_ih.T), np.ascontiguousarray(w_hh.T), b_ih.copy(),
                 b_hh.copy())
            )  # fmt: skip

    @staticmethod
    def key_of(gru: nn.GRU) -> tuple:
        """Identity and version of every weight: changes when an optimiser or a load writes."""
        return tuple((p.data_ptr(), p._version) for p in gru.parameters())

    def matches(self, gru: nn.GRU) -> bool:
        return self._key == self.key_of(gru)

    def last_output(self, u: np.ndarray) -> np.ndarray:
        """``u`` (B, T, D_in) float32 -> the last layer's output at the last tick (B, H)."""
        x = np.ascontiguousarray(u, dtype=np.float32)
        n_b, n_t, _ = x.shape
        for w_ih_t, w_hh_t, b_ih, b_hh in self.layers:
            gi = (x.reshape(n_b * n_t, -1) @ w_ih_t + b_ih).reshape(n_b, n_t, -1)
            out = np.empty((n_b, n_t, self.hidden), dtype=np.float32)
            _recurrence(gi, w_hh_t, b_hh, out)
            x = out
        return x[:, -1].copy()
