"""The soak harness: falls recorded and reset, memory sampled, observations checked (its bench
section: tests/bench/test_bench.py)."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.study.soak import rss_bytes, soak


def test_a_short_soak_records_falls_memory_and_finiteness():
    def tilted(obs, info):  # a roll estimate 0.4 rad off: the MPC topples the robot
        a = info["true_state"].astype(np.float32)
        a[0] += 0.4
        return a

    out = soak(seconds=5.0, estimator=tilted, episode_seconds=5.0, sample_every=1.0,
               reference_seconds=2.0)  # fmt: skip
    assert out["steps"] == 1000 and out["simulated_seconds"] == pytest.approx(5.0)
    assert out["n_falls"] >= 1 and out["episodes"] == out["n_falls"] + 1
    fall = out["falls"][0]
    assert 0 < fall["episode_time"] <= fall["time"] + 1e-9 <= 5.0 and len(fall["position"]) == 3
    assert out["non_finite_observations"] == 0 and 0 < out["max_abs_obs"] <= 1e6
    mem = out["memory"]
    assert len(mem["samples"]) == 6 and mem["reference_seconds"] == pytest.approx(2.0)
    assert mem["final_mib"] > 10 and np.isfinite(mem["growth_percent"])
    assert rss_bytes() > 10 * 2**20


def test_bad_soak_settings_are_refused():
    with pytest.raises(ValueError, match="estimator 'oracle' was renamed 'truth'"):
        soak(seconds=1.0, estimator="oracle")
    with pytest.raises(ValueError, match="soak estimator: expected a registry name"):
        soak(seconds=1.0, estimator=3)
    with pytest.raises(ValueError, match="soak seconds"):
        soak(seconds=0)


@pytest.mark.slow
def test_two_simulated_minutes_with_the_kf_fed_to_the_mpc():
    """The soak bench's setting on a shorter budget: no fall, never a non-finite observation,
    memory flat after the first half minute (the bench's hour: ``optistate bench only=soak``)."""
    out = soak(terrain="flat", estimator="optistate_kf", seconds=120.0, sample_every=5.0,
               reference_seconds=30.0, episode_seconds=60.0)  # fmt: skip
    assert out["non_finite_observations"] == 0 and out["max_abs_obs"] <= 1e6
    assert out["n_falls"] == 0 and out["action_fallbacks"] == 0
    assert out["memory"]["growth_percent"] <= 10.0
