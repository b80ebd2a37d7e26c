"""Relabel readouts: how a sequence model's window outputs become one reward per transition."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.relabel.relabel import (
    READOUTS,
    relabel_dataset,
    relabel_fidelity,
    relabel_rewards,
    tiled_segment_returns,
)
from tests.conftest import make_dataset
from tests.relabel.relabel_fixtures import H, hand_window, tiny_model

SEQUENCE_MODELS = ("pt", "prefmmt", "prefmoe")


@pytest.mark.parametrize("name", SEQUENCE_MODELS)
def test_window_readout_is_each_windows_score_over_its_real_steps(name: str, data) -> None:
    net = tiny_model(name, data)
    got = relabel_rewards(net, data, H, batch_size=5, readout="window")
    with torch.no_grad():
        want = [net(*w).score.item() / int(w[3].sum()) for w in (hand_window(data, t, H) for t in range(len(data)))]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", SEQUENCE_MODELS)
def test_window_full_readout_reads_an_episodes_first_steps_from_its_first_full_window(name: str, data) -> None:
    net = tiny_model(name, data)
    got = relabel_rewards(net, data, H, batch_size=4, readout="window-full")
    window = relabel_rewards(net, data, H, readout="window")
    position = data.step_in_episode()
    assert data.episode_lengths.min() >= H  # every episode of the fixture has a full window
    with torch.no_grad():
        first = [net(*hand_window(data, int(s) + H - 1, H)).score.item() / H for s in data.episode_starts]
    np.testing.assert_allclose(got[position >= H - 1], window[position >= H - 1], rtol=1e-5, atol=1e-6)  # full: as is
    early = position < H - 1
    np.testing.assert_allclose(got[early], np.asarray(first)[data.episode_index()[early]], rtol=1e-5, atol=1e-6)
    assert not np.allclose(got[early], window[early])  # the short start windows read otherwise


def test_window_full_gives_every_step_of_an_episode_shorter_than_the_window_its_whole_window() -> None:
    short = make_dataset(n_episodes=3, length=4)
    net = tiny_model("prefmoe", short)
    got = relabel_rewards(net, short, H, readout="window-full")
    with torch.no_grad():
        whole = [net(*hand_window(short, e * 4 + 3, H)).score.item() / 4 for e in range(3)]
    np.testing.assert_allclose(got, np.repeat(whole, 4), rtol=1e-5, atol=1e-6)


def test_window_full_reports_progress_for_every_transition(data) -> None:
    class Count:
        n = 0

        def update(self, k: int) -> None:
            self.n += k

    bar = Count()
    relabel_rewards(tiny_model("pt", data), data, H, batch_size=3, readout="window-full", progress=bar)
    assert bar.n == len(data)


@pytest.mark.parametrize("name", SEQUENCE_MODELS)
def test_covering_readout_averages_every_covering_windows_output_at_that_position(name: str, data) -> None:
    net = tiny_model(name, data)
    got = relabel_rewards(net, data, H, batch_size=7, readout="covering")
    start = np.repeat(data.episode_starts, data.episode_lengths)
    end = np.repeat(data.episode_ends, data.episode_lengths)  # one past the episode's last transition
    with torch.no_grad():
        outputs = [net(*hand_window(data, e, H)).rewards[0].numpy() for e in range(len(data))]
    for t in (0, 3, 5, 6, 10, 11, 16, len(data) - 1):  # starts, middles and ends of the 11-step episodes
        covering = [outputs[e][H - 1 - (e - t)] for e in range(t, min(t + H, end[t]))]
        assert start[t] <= t < end[t]
        assert got[t] == pytest.approx(float(np.mean(covering)), rel=1e-5, abs=1e-6)


def test_tiled_readout_reads_training_like_windows_and_the_remainder_from_the_last_full_window(data) -> None:
    net = tiny_model("prefmoe", data)
    got = relabel_rewards(net, data, H, readout="tiled")
    np.testing.assert_array_equal(got, relabel_rewards(net, data, H, stride=H, readout="last"))
    length = int(data.episode_lengths[0])
    assert length % H != 0  # the fixture's episodes leave a remainder
    with torch.no_grad():
        first = net(*hand_window(data, H - 1, H)).rewards[0].numpy()  # steps 0..H-1, timesteps 1..H
        last = net(*hand_window(data, length - 1, H)).rewards[0].numpy()  # the episode's last H steps
    np.testing.assert_allclose(got[:H], first, rtol=1e-5, atol=1e-6)
    tail = length % H
    np.testing.assert_allclose(got[length - tail : length], last[H - tail :], rtol=1e-5, atol=1e-6)


def test_an_episode_shorter_than_the_window_is_one_short_window_in_every_readout() -> None:
    short = make_dataset(n_episodes=3, length=4)
    net = tiny_model("prefmmt", short)
    with torch.no_grad():
        whole = net(*hand_window(short, 3, H))  # the first episode, left-padded, timesteps 1..4
    np.testing.assert_allclose(relabel_rewards(net, short, H, readout="tiled")[:4], whole.rewards[0, H - 4 :],
                               rtol=1e-5, atol=1e-6)
    assert relabel_rewards(net, short, H, readout="window")[3] == pytest.approx(whole.score.item() / 4, rel=1e-5)


def test_a_markovian_model_gives_the_same_rewards_under_every_readout(data) -> None:
    net = tiny_model("mr", data)
    first = relabel_rewards(net, data, H)
    for readout in READOUTS:
        np.testing.assert_array_equal(relabel_rewards(net, data, H, readout=readout), first)


def test_readouts_differ_for_a_sequence_model(data) -> None:
    net = tiny_model("prefmoe", data)
    outs = {r: relabel_rewards(net, data, H, readout=r) for r in READOUTS}
    for a in READOUTS:
        for b in READOUTS:
            assert a == b or not np.allclose(outs[a], outs[b])


def test_an_unknown_readout_and_a_stride_with_another_readout_are_refused(data) -> None:
    net = tiny_model("pt", data)
    with pytest.raises(PrefMoEError, match="unknown readout 'middle'"):
        relabel_rewards(net, data, H, readout="middle")
    with pytest.raises(PrefMoEError, match="applies to the `last` readout only"):
        relabel_rewards(net, data, H, stride=2, readout="window")


def test_relabel_dataset_records_the_readout(data) -> None:
    net = tiny_model("pt", data)
    out = relabel_dataset(net, {"model": "pt", "segment_len": H}, data, readout="covering")
    assert out.metadata["relabel"]["readout"] == "covering"
    mr = relabel_dataset(tiny_model("mr", data), {"model": "mr", "segment_len": H}, data, readout="covering")
    assert mr.metadata["relabel"]["readout"] == "markovian"


def test_a_relabel_that_names_no_readout_reads_the_model_with_its_classs_default(data, monkeypatch) -> None:
    from prefmoe.models.pt import PreferenceTransformer

    net = tiny_model("pt", data)
    assert relabel_dataset(net, {"model": "pt", "segment_len": H}, data).metadata["relabel"]["readout"] == \
        PreferenceTransformer.default_readout
    monkeypatch.setattr(PreferenceTransformer, "default_readout", "last")
    assert relabel_dataset(net, {"model": "pt", "segment_len": H}, data).metadata["relabel"]["readout"] == "last"
    monkeypatch.setattr(PreferenceTransformer, "default_readout", "window")
    out = relabel_dataset(net, {"model": "pt", "segment_len": H}, data)
    assert out.metadata["relabel"]["readout"] == "window"
    np.testing.assert_array_equal(out.rewards, relabel_rewards(net, data, H, readout="window"))
    np.testing.assert_array_equal(relabel_rewards(net, data, H), out.rewards)


def test_tiled_segment_returns_sum_each_episodes_full_segments_and_leave_the_remainder_out() -> None:
    ds = make_dataset(n_episodes=2, length=14)
    r = np.arange(28, dtype=np.float64)
    # horizon 6: each episode of 14 gives segments [0..5], [6..11]; its last 2 steps are left out
    want = [r[0:6].sum(), r[6:12].sum(), r[14:20].sum(), r[20:26].sum()]
    np.testing.assert_allclose(tiled_segment_returns(ds, r, 6), want)


def test_tiled_segment_returns_follow_unequal_episodes_and_skip_one_shorter_than_a_segment() -> None:
    base = make_dataset(n_episodes=1, length=30)
    timeouts = np.zeros(30, bool)
    timeouts[[12, 16, 29]] = True  # episodes of 13, 4 and 13 steps
    ds = dataclasses.replace(base, timeouts=timeouts, terminals=np.zeros(30, bool))
    r = np.arange(30, dtype=np.float64)
    want = [r[0:6].sum(), r[6:12].sum(), r[17:23].sum(), r[23:29].sum()]
    np.testing.assert_allclose(tiled_segment_returns(ds, r, 6), want)
    assert tiled_segment_returns(ds, r, 14).size == 0


def test_segment_fidelity_of_the_true_rewards_is_one(data) -> None:
    assert relabel_fidelity(data, data.rewards, horizon=H)["spearman_segment"] == pytest.approx(1.0)
    assert relabel_fidelity(data, -data.rewards, horizon=H)["spearman_segment"] == pytest.approx(-1.0)
