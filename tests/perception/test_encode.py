"""``optistate encode`` attaches latents to a dataset, and THE equality: the env's online
``depth_latent`` of a frame equals the encoder's latent of that frame and the latent ``encode``
stored for it in a dataset collected with the same env settings."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import optistate_env  # noqa: F401
from optistate_env.cli import main
from optistate_env.data.dataset import open_dataset
from optistate_env.perception import load_encoder
from optistate_env.perception.encoder import file_sha256


@pytest.fixture(scope="module")
def encoded(vit_dataset, checkpoint):
    assert main(["encode", f"dataset={vit_dataset}", f"checkpoint={checkpoint}",
                 "batch_size=16", "progress=false"]) == 0  # fmt: skip
    return open_dataset(vit_dataset)


def test_encode_attaches_a_latent_to_every_frame(encoded, checkpoint):
    ds = encoded
    assert ds.latents.shape == (60, 128) and ds.latents.dtype == torch.float32
    enc_meta = ds.meta["latents"]["encoder"]
    assert enc_meta["sha256"] == file_sha256(checkpoint)
    assert enc_meta["checkpoint"] == str(checkpoint.resolve())
    assert enc_meta["config"]["embed_dim"] == 128 and enc_meta["normalisation"]["max_range_m"] == 5
    enc = load_encoder(checkpoint)  # the default precision, "auto", like encode's and the env's
    assert enc_meta["precision"] == enc.precision
    np.testing.assert_array_equal(
        ds.latents[5:9].numpy(), enc.encode_mm_batch(ds.frames["depth_mm"][5:9])
    )
    assert ds.tick_latents().shape == (ds.ticks.shape[0], 128)


def test_encode_refuses_bad_settings(vit_dataset, caplog):
    assert main(["encode", f"dataset={vit_dataset}"]) == 2
    assert "checkpoint=... is required" in caplog.text


def test_the_envs_online_latent_equals_the_offline_one(encoded, checkpoint):
    """Trajectory 0 replayed in a fresh env with the encoder, reset with the seed its record
    holds; the KF policy's action is the observed kf_state."""
    ds = encoded
    enc = load_encoder(checkpoint)
    env = gym.make("OptiState/Estimation-v0", terrain="flat", episode_seconds=0.5,
                   encoder=str(checkpoint), depth=True)  # fmt: skip
    assert env.observation_space["depth_latent"].shape == (10, 128)
    obs, info = env.reset(seed=ds.trajectory_records()[0]["seed"])
    checked = 0
    for k in range(0, 40):
        if k:
            obs, _, _, _, info = env.step(obs["kf_state"])
        if not info["depth_new"]:
            continue
        online = obs["depth_latent"][-1]
        assert obs["depth_latent"].shape == (10, 128)
        np.testing.assert_array_equal(online, enc.encode(obs["depth"]))
        row = int(info["depth_frame"])  # trajectory 0's frames are the dataset's first rows
        assert int(ds.frames["traj_id"][row]) == 0
        mm = np.clip(np.rint(obs["depth"] * 1000.0), 0, 32767).astype(np.int16)
        np.testing.assert_array_equal(ds.frames["depth_mm"][row].numpy(), mm)
        np.testing.assert_array_equal(online, ds.latents[row].numpy())
        checked += 1
    assert checked >= 10
    env.close()


def test_the_env_refuses_a_bad_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        gym.make("OptiState/Estimation-v0", encoder=str(tmp_path / "none.pt"))
