"""Data-parallel GRU training on Ray Train (``optistate train-gru workers=N``).

:func:`train_on_ray` runs the recipe of :mod:`trainers.train_gru` as ``N`` workers of Ray
Train's ``TorchTrainer`` (``ScalingConfig(num_workers=N, use_gpu=False)``, the gloo backend on
CPU), on the Ray cluster at ``address`` (None: ``RAY_ADDRESS``; neither: a local Ray with
``workers × threads`` CPUs that the run starts and shuts down). Each worker runs the same
:func:`trainers.train_gru._train` with a :class:`GradientShard`:

- every worker seeds, builds the model and draws the *global* batch sequence exactly as one
  process does (same ``seed``, same ``make_batches``), so all hold the same global batch of
  ``optim.batch_size`` windows at every step;
- rank ``r`` takes its contiguous share of rows ``[r·b, (r+1)·b)``, ``b = batch_size / N``,
  and computes :func:`~trainers.train_gru.gru_loss` on them with ``shares``: its state and μ
  means scaled by its fraction of the global batch's rows in each term (``mu_only`` windows
  can make those fractions unequal), so the workers' losses *sum* to the one-process loss of
  the global batch, and so do their gradients;
- the gradients are summed with one ``torch.distributed.all_reduce`` of a flat buffer after
  ``backward``; then every worker clips (the same summed gradients, so the same norm) and steps
  its own Adam, and the weights stay equal on every worker.

Why not DDP (``ray.train.torch.prepare_model``): DDP averages gradients only for a backward
that follows a call of the wrapped module's ``forward``; :func:`gru_loss` calls
``forward_normalised`` and ``normalise_targets``, so behind DDP nothing would be synchronised.
An explicit all-reduce also lets the shares weigh by row counts, which DDP's plain mean does
not.

Only rank 0 validates, logs (``CSVLogger``), writes ``best.pt``, ``last.pt`` and
``metrics.json``, in the format and folders of a one-process run: ``logger.out`` (and
``checkpoint.dir``, ``data.dataset``) must be folders every node can reach. Relative paths are
taken from the driver's working folder.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from optistate_env.data.dataset import open_dataset
from optistate_env.learning.gru import GRUConfig, GRUEstimator
from trainers import train_gru

__all__ = ["GradientShard", "train_on_ray"]

log = logging.getLogger(__name__)

_INSTALL = "pip install -c optistate_env/constraints.txt -e '.[ray]'"


class GradientShard:
    """One worker's part of each data-parallel step: rank ``rank`` of ``world`` workers (an
    initialised ``torch.distributed`` process group)."""

    def __init__(self, rank: int, world: int, seed: int = 0) -> None:
        self.rank, self.world, self.seed, self._step = int(rank), int(world), int(seed), 0

    def rows(self, batch_size: int) -> slice:
        """This worker's contiguous rows of a global batch of ``batch_size`` rows."""
        if batch_size % self.world:
            raise ValueError(
                f"optim.batch_size: expected a multiple of workers={self.world}, got {batch_size}"
            )
        b = batch_size // self.world
        return slice(self.rank * b, (self.rank + 1) * b)

    def broadcast(self, model: torch.nn.Module) -> None:
        """Every worker's weights become rank 0's."""
        for t in model.state_dict().values():
            dist.broadcast(t, src=0)

    def agree(self, stop: bool) -> bool:
        """Rank 0's ``stop`` on every worker (each calls it at the same step)."""
        flag = torch.tensor([1 if stop else 0], dtype=torch.int64)
        dist.broadcast(flag, src=0)
        return bool(flag.item())

    def shares(self, mu_only: torch.Tensor | None, rows: slice, batch_size: int) -> tuple:
        """(state, μ) fractions of the global batch's rows in each term that ``rows`` hold."""
        if mu_only is None:
            f = (rows.stop - rows.start) / batch_size
            return f, f
        n_mu, mine = int(mu_only.sum()), int(mu_only[rows].sum())
        n_est, mine_est = batch_size - n_mu, (rows.stop - rows.start) - mine
        return (mine_est / n_est if n_est else 0.0), (mine / n_mu if n_mu else 0.0)

    def backward(
        self, model: GRUEstimator, td: Any, mcfg: GRUConfig, mu_weight: float, mu_loss: str
    ) -> tuple[float, float]:
        """Gradients of the global batch ``td``'s loss in ``model``'s ``.grad`` (this worker's
        share, then summed over the workers); returns the global loss and μ term."""
        batch_size = int(td.shape[0])
        rows = self.rows(batch_size)
        features, truth_last, lat, mu_only = train_gru._batch_inputs(td, mcfg, rows)
        full_mu_only = td[train_gru.MU_ONLY_KEY][:, -1] if mu_only is not None else None
        shares = self.shares(full_mu_only, rows, batch_size)
        with torch.random.fork_rng(devices=[], enabled=mcfg.dropout > 0):
            if mcfg.dropout > 0:  # dropout masks of this worker's own (the batch stream untouched)
                torch.manual_seed(hash((self.seed, self._step, self.rank)) % 2**63)
            loss, parts = train_gru.gru_loss(
                model, features, truth_last, lat, mu_weight, mu_loss, mu_only, shares
            )
            loss.backward()
        self._step += 1
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads] + [torch.zeros(2, dtype=grads[0].dtype)])
        flat[-2], flat[-1] = loss.item(), parts["loss_mu"]
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        n = 0
        for g in grads:
            g.copy_(flat[n : n + g.numel()].view_as(g))
            n += g.numel()
        return float(flat[-2]), float(flat[-1])


def _worker(config: dict[str, Any]) -> None:
    """Ray Train's per-worker loop: one :func:`trainers.train_gru._train` with its shard."""
    import ray.train

    if os.path.isdir(config["cwd"]):  # relative paths as the driver gave them
        os.chdir(config["cwd"])
    torch.set_num_threads(int(config["threads"]))
    ctx = ray.train.get_context()
    cfg = config["cfg"]
    shard = GradientShard(ctx.get_world_rank(), ctx.get_world_size(), int(cfg["seed"]))
    train_gru._train(cfg, shard)  # rank 0 writes {out}/metrics.json


def train_on_ray(cfg: dict[str, Any]) -> dict[str, Any]:
    """:func:`trainers.train_gru.train` on ``cfg["workers"]`` Ray Train workers (module
    docstring); returns rank 0's summary, the ``metrics.json`` it wrote.

    Raises:
        ValueError: Ray Train is not installed or ``data.dataset`` is not a dataset (both
            before Ray starts), the cluster at ``address`` does not answer or runs other
            package versions, a node cannot write ``logger.out``, or a worker refused the
            settings (its message).
    """
    try:
        from ray.train import RunConfig, ScalingConfig
        from ray.train.torch import TorchConfig, TorchTrainer

        from optistate_env.data import ray_engine
    except ImportError as e:
        raise ValueError(
            f"train-gru workers={cfg['workers']} needs Ray Train ({e}): {_INSTALL}"
        ) from None
    open_dataset(cfg["data"]["dataset"])  # a missing dataset refused before Ray starts
    workers, threads = int(cfg["workers"]), int(cfg["threads"] or 1)
    out = Path(cfg["logger"]["out"]).absolute()
    session = ray_engine.connect(cfg["address"], workers * threads)
    try:
        nodes = ray_engine.preflight(out, what="logger.out")
        log.info("train-gru workers=%d: %s, %d node(s)", workers, session, nodes)
        trainer = TorchTrainer(
            _worker,
            train_loop_config={"cfg": cfg, "threads": threads, "cwd": os.getcwd()},
            scaling_config=ScalingConfig(
                num_workers=workers, use_gpu=False, resources_per_worker={"CPU": threads}
            ),
            torch_config=TorchConfig(backend="gloo"),
            run_config=RunConfig(name=f"{cfg['logger']['exp_name']}_ray", storage_path=str(out)),
        )
        try:
            trainer.fit()
        except Exception as e:  # a worker's own refusal (ValueError) comes back as itself
            failures = getattr(e, "worker_failures", None) or {}
            for err in failures.values():
                if isinstance(err, ValueError):
                    raise ValueError(str(err)) from e
            raise
    finally:
        session.close()
    return json.loads((out / "metrics.json").read_text())
