"""Encoder latency for ``optistate bench only=vit`` (an untrained model with the paper's config:
the weights do not change the cost), for each precision, measured in one run, with the bfloat16
path's deviation from float32."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from optistate_env.perception.encoder import DepthEncoder
from optistate_env.perception.fast import bf16_native, resolve_precision
from optistate_env.perception.vit import AugmentConfig, ViTAutoencoder, ViTConfig, augment

__all__ = ["bench_vit"]

TARGET_MS = 5.0  # per frame, batch 1: the camera's 60 Hz leaves 16.7 ms for everything


def _median_ms(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def _interleaved_ms(fns: dict[str, Any], repeats: int, rounds: int = 5) -> dict[str, float]:
    """Median ms of each function, measured in alternating rounds (load changes hit all)."""
    ts: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        for _ in range(3):
            fn()
    for _ in range(rounds):
        for k, fn in fns.items():
            for _ in range(max(1, repeats // rounds)):
                t0 = time.perf_counter()
                fn()
                ts[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v) * 1e3) for k, v in ts.items()}


def bench_vit(repeats: int = 50, batch: int = 32, train_repeats: int = 3) -> dict[str, Any]:
    """Median milliseconds: ``DepthEncoder.encode`` of one 224×224 frame (normalisation
    included) at each precision (fp32, and bf16 where the CPU has native bfloat16) with one
    thread, interleaved in one run; the default (``"auto"``) precision with torch's thread
    setting and per frame in a batch of ``batch``; bf16's deviation from fp32 over the batch;
    and one training step (augment, forward, MSE, backward, AdamW) on a batch of ``batch``."""
    torch.manual_seed(0)
    cfg = ViTConfig()
    model = ViTAutoencoder(cfg)
    auto = resolve_precision("auto")
    encs = {"fp32": DepthEncoder(model, precision="fp32")}
    if bf16_native():
        encs["bf16"] = DepthEncoder(model, precision="bf16")
    enc = encs[auto]
    rng = np.random.default_rng(0)
    frames = rng.uniform(0.2, 1.5, (batch, cfg.img_size, cfg.img_size)).astype(np.float32)
    frames[rng.random(frames.shape) < 0.02] = 0.0
    single = _median_ms(lambda: enc.encode(frames[0]), repeats)
    batched = _median_ms(lambda: enc.encode_batch(frames), max(5, repeats // 10)) / batch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # on a busy machine, threads waiting on each other cost most
    try:
        per_precision = _interleaved_ms(
            {k: (lambda e=e: e.encode(frames[0])) for k, e in encs.items()}, 2 * repeats
        )
    finally:
        torch.set_num_threads(threads)
    single_1t = per_precision[auto]
    accuracy: dict[str, Any] = {}
    if "bf16" in encs:
        ref = encs["fp32"].encode_batch(frames).astype(np.float64)
        got = encs["bf16"].encode_batch(frames).astype(np.float64)
        rel = np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)
        accuracy = {
            "bf16_vs_fp32_max_abs": float(np.abs(got - ref).max()),
            "bf16_vs_fp32_rel_l2_median": float(np.median(rel)),
            "bf16_vs_fp32_rel_l2_max": float(rel.max()),
        }

    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=4e-4, betas=(0.9, 0.95), weight_decay=0.1)
    g = torch.Generator().manual_seed(0)
    x = torch.from_numpy(frames / 5.0)[:, None]
    aug = AugmentConfig()

    def step() -> None:
        xa = augment(x, g, aug)
        recon, _ = model(xa)
        loss = torch.nn.functional.mse_loss(recon, xa)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    train_ms = _median_ms(step, train_repeats, warmup=1)
    return {
        "config": cfg.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "torch_threads": threads,
        "precision_auto": auto,
        "bf16_native": bf16_native(),
        "encode_ms_batch1_median_1thread_by_precision": per_precision,
        **accuracy,
        "encode_ms_batch1_median": single,
        "encode_ms_batch1_median_1thread": single_1t,
        "encode_ms_per_frame_batch": batched,
        "batch": batch,
        "train_step_ms_batch": train_ms,
        "target_ms": TARGET_MS,
        "meets_target": bool(min(single, single_1t) <= TARGET_MS),
    }
