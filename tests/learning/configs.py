"""The tiny train-gru config the learning tests run (a few steps of a small GRU)."""

from __future__ import annotations

from typing import Any

from trainers.train_gru import make_config


def tiny_config(dataset, out, **over: Any) -> dict:
    """The trainer's defaults with a no_vision 2 × 32 GRU for 80 steps on ``dataset``, logging
    into ``out``; ``over``: further ``key.path=value`` overrides."""
    base = {
        "data.dataset": str(dataset),
        "model.variant": "no_vision",
        "model.hidden": 32,
        "model.layers": 2,
        "optim.lr": 3e-3,
        "optim.batch_size": 32,
        "optim.steps": 80,
        "logger.out": str(out),
        "logger.log_every": 20,
        "logger.progress": False,
        "checkpoint.eval_every": 40,
    }
    return make_config({**base, **over})
