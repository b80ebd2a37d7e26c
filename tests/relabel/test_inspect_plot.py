from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.relabel.inspect_plot import episode_trace, plot_episode
from prefmoe.relabel.relabel import READOUTS, relabel_rewards
from tests.relabel.relabel_fixtures import H, tiny_model


@pytest.mark.parametrize("readout", [None, *READOUTS])
def test_trace_rewards_are_the_relabeled_ones_and_gates_are_distributions(data, readout) -> None:
    """Every readout (None: the model's default) traces the rewards `prefmoe relabel` writes for that episode."""
    net = tiny_model("prefmoe", data)
    trace = episode_trace(net, data, 1, H, batch_size=4, readout=readout)
    sl = data.episode_slice(1)
    np.testing.assert_allclose(trace.learned, relabel_rewards(net, data, H, readout=readout)[sl], rtol=1e-5,
                               atol=1e-6)
    assert trace.readout == (readout or type(net).default_readout)
    np.testing.assert_array_equal(trace.true, data.rewards[sl])
    assert trace.gates.shape == (sl.stop - sl.start, 3)
    np.testing.assert_allclose(trace.gates.sum(axis=1), 1.0, rtol=1e-5)


def test_models_without_gates_trace_none_and_still_plot(data, tmp_path) -> None:
    trace = episode_trace(tiny_model("pt", data), data, 0, H)
    assert trace.gates is None
    png = plot_episode(trace, tmp_path / "pt.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_plot_with_gates_writes_a_png(data, tmp_path) -> None:
    png = plot_episode(episode_trace(tiny_model("prefmoe", data), data, 0, H), tmp_path / "sub" / "moe.png", "t")
    assert png.stat().st_size > 1000


def test_a_markovian_trace_reads_each_transition_whatever_the_readout(data) -> None:
    net = tiny_model("mr", data)
    trace = episode_trace(net, data, 1, H, readout="window")
    assert trace.readout == "markovian" and trace.gates is None
    np.testing.assert_allclose(trace.learned, relabel_rewards(net, data, H)[data.episode_slice(1)], rtol=1e-6)


def test_episode_out_of_range_is_refused(data) -> None:
    with pytest.raises(PrefMoEError, match="out of range"):
        episode_trace(tiny_model("mr", data), data, data.n_episodes, H)
