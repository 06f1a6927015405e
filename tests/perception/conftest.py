"""A small collected dataset and a ViT trained on it for one or two steps (shared by the
perception tests; the training goes through the ``optistate train-vit`` command).

Torch runs one intra-op thread in these tests: batch-1 encodes on a shared 2-core machine are
many times slower with two threads than with one (threads wait on each other), see
``docs/perception.md``."""

from __future__ import annotations

import json

import pytest
import torch

SEED = 11
SMALL = {"terrains": "flat", "seconds": 0.5, "trajectories": 2, "workers": 1,
         "frames_per_batch": 50, "progress": False, "seed": SEED, "depth": True}  # fmt: skip


@pytest.fixture(scope="package", autouse=True)
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="package")
def vit_dataset(tmp_path_factory):
    from optistate_env.data.collect import collect

    out = tmp_path_factory.mktemp("vit_ds") / "d"
    written = collect({**SMALL, "out": str(out)})
    assert written["trajectories"] == 2 and written["frames"] == 60
    return out


@pytest.fixture(scope="package")
def trained(vit_dataset, tmp_path_factory):
    """``optistate train-vit`` at full size (224×224, the paper's ViT), 2 steps of batch 4."""
    from optistate_env.cli import main

    out = tmp_path_factory.mktemp("vit_run")
    args = [f"dataset={vit_dataset}", f"out={out}", "epochs=1", "max_steps=2", "batch_size=4",
            "val_max_frames=8", "recon_frames=2", "progress=false"]  # fmt: skip
    assert main(["train-vit", *args]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="package")
def checkpoint(trained):
    return trained[0] / "best.pt"
