"""GRU inference latency (``optistate bench only=gru``): the paper's size (4 × 128, window 10)
at batch 1 on this machine's CPU, windowed and streaming; medians in microseconds.

The paper quotes up to 1,600 Hz for its GRU on a laptop GPU (Quadro 3200); these figures are
CPU-only (torch intra-op threads as reported), with random weights (latency does not depend on
the weights) and the normaliser inside the timed call.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch

from optistate_env.conventions import N_FEATURES
from optistate_env.learning.gru import GRUConfig, GRUEstimator, GRUStreamer, fit_normaliser
from optistate_env.learning.policy import LearnedEstimator

__all__ = ["bench_gru"]


def _median_us(fn, repeats: int, warmup: int = 20) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(times))


def _model(variant: str) -> GRUEstimator:
    cfg = GRUConfig(variant=variant)
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(64, N_FEATURES, generator=g)
    lat = torch.randn(64, cfg.latent_dim, generator=g) if cfg.uses_vision else None
    norm = fit_normaliser(cfg, feats, feats[:, :12].double(), lat, fitted_on={"split": "train"})
    torch.manual_seed(0)
    return GRUEstimator(cfg, norm).eval()


def bench_gru(repeats: int = 300, threads: int | None = 1) -> dict[str, Any]:
    """Median latency (µs) and rate (Hz) of one estimate at batch 1 for the no_vision and full
    variants: the windowed call (10 ticks from a zero state), the streaming step of each mode,
    the NumPy ``estimate`` helper; and windowed throughput at batch 64."""
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    out: dict[str, Any] = {
        "torch": torch.__version__,
        "load_average_1min": os.getloadavg()[0],  # other processes share the cores
        "torch_threads": torch.get_num_threads(),
        "window": 10,
        "hidden": 128,
        "layers": 4,
        "paper_hz_gpu": 1600,
    }
    try:
        for variant in ("no_vision", "full"):
            m = _model(variant)
            lat_dim = m.cfg.latent_dim
            w = torch.randn(1, 10, N_FEATURES)
            lat = torch.randn(1, 10, lat_dim) if m.cfg.uses_vision else None
            row, lrow = w[0, 0], None if lat is None else lat[0, 0]
            wb = torch.randn(64, 10, N_FEATURES)
            latb = torch.randn(64, 10, lat_dim) if m.cfg.uses_vision else None
            res: dict[str, Any] = {}
            with torch.inference_mode():
                us = _median_us(lambda m=m, w=w, lat=lat: m(w, lat), repeats)
                res["window_batch1_us"], res["window_batch1_hz"] = us, 1e6 / us
                us = _median_us(lambda m=m, wb=wb, latb=latb: m(wb, latb), max(repeats // 10, 20))
                res["window_batch64_windows_per_s"] = 64e6 / us
            for mode in ("carry", "window"):
                s = GRUStreamer(m, mode)
                us = _median_us(lambda s=s, row=row, lrow=lrow: s.step(row, lrow), repeats)
                res[f"stream_{mode}_step_us"], res[f"stream_{mode}_hz"] = us, 1e6 / us
            est = LearnedEstimator(m)
            wn = w[0].numpy()
            ln = None if lat is None else lat[0].numpy()
            us = _median_us(lambda est=est, wn=wn, ln=ln: est.estimate(wn, ln), repeats)
            res["estimate_numpy_us"] = us
            out[variant] = res
    finally:
        torch.set_num_threads(old)
    return out
