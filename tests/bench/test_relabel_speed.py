from __future__ import annotations

import numpy as np

from prefmoe.bench.relabel_speed import measure_relabel_speed, random_episodes


def test_random_episodes_have_the_requested_length() -> None:
    ds = random_episodes(2500, 1000, 4, 2)
    np.testing.assert_array_equal(ds.episode_lengths, [1000, 1000, 500])
    assert not ds.terminals.any()


def test_speed_reports_throughput_and_flops_per_model() -> None:
    r = measure_relabel_speed(models=("mr", "prefmoe"), preset="smoke", n_transitions=200, episode_length=50,
                              obs_dim=4, act_dim=2, batch_size=32)
    assert set(r) == {"mr", "prefmoe"}
    assert r["mr"]["horizon"] == 1 and r["prefmoe"]["horizon"] == 20
    for row in r.values():
        assert row["transitions_per_s"] > 0 and row["gflops_per_s"] > 0 and row["transitions"] == 200
    assert r["mr"]["readout"] == "markovian" and r["prefmoe"]["readout"] == "window"  # PrefMoE's default


def test_a_readout_that_runs_the_whole_window_costs_more_flops_than_last() -> None:
    kwargs = {"models": ("pt",), "preset": "smoke", "n_transitions": 200, "episode_length": 50, "obs_dim": 4,
              "act_dim": 2, "batch_size": 32}
    last, window = (measure_relabel_speed(readout=r, **kwargs)["pt"] for r in ("last", "window"))
    assert (last["readout"], window["readout"]) == ("last", "window")
    # flops per second times seconds: the work of the whole relabel
    assert window["gflops_per_s"] * window["seconds"] > 2 * last["gflops_per_s"] * last["seconds"]
    strided = measure_relabel_speed(stride=5, **kwargs)["pt"]
    assert strided["readout"] == "last" and strided["stride"] == 5
