from __future__ import annotations

import numpy as np
import pytest
import torch

from prefmoe.errors import PrefMoEError
from prefmoe.relabel.relabel import TRUE_REWARD, relabel_dataset, relabel_fidelity, relabel_horizon, relabel_rewards
from prefmoe.relabel.windows import stride_targets
from tests.conftest import make_dataset
from tests.relabel.relabel_fixtures import H, hand_window, tiny_model

MODELS = ("mr", "pt", "prefmmt", "prefmoe")


def _loop_rewards(net, ds, horizon: int, readout: str = "last") -> np.ndarray:
    """The plain per-transition loop: each window built by hand, one forward each; the reward at its last position
    (`last`) or its score over its steps (`window`)."""
    out = np.empty(len(ds), dtype=np.float32)
    with torch.no_grad():
        for t in range(len(ds)):
            window = hand_window(ds, t, horizon)
            o = net(*window)
            out[t] = o.rewards[0, -1].item() if readout == "last" else o.score.item() / window[3].sum().item()
    return out


@pytest.mark.parametrize("readout", ["last", "window"])
@pytest.mark.parametrize("name", MODELS)
def test_batched_relabel_equals_the_per_transition_loop(name: str, readout: str, data) -> None:
    net = tiny_model(name, data)
    batched = relabel_rewards(net, data, H, batch_size=7, readout=readout)
    expected = _loop_rewards(net, data, 1 if net.markovian else H, "last" if net.markovian else readout)
    np.testing.assert_allclose(batched, expected, rtol=1e-5, atol=1e-6)


def test_markovian_relabel_scores_each_transition_on_its_own(data) -> None:
    net = tiny_model("mr", data)
    direct = net(torch.from_numpy(data.observations)[:, None], torch.from_numpy(data.actions)[:, None],
                 torch.ones(len(data), 1, dtype=torch.long), torch.ones(len(data), 1, dtype=torch.bool))
    np.testing.assert_allclose(relabel_rewards(net, data, H), direct.rewards[:, 0].detach().numpy(), rtol=1e-6)


def test_relabel_does_not_depend_on_the_batch_size(data) -> None:
    net = tiny_model("prefmoe", data)
    np.testing.assert_allclose(relabel_rewards(net, data, H, batch_size=1), relabel_rewards(net, data, H),
                               rtol=1e-5, atol=1e-6)


def test_stride_one_is_exact_and_stride_s_reads_the_last_s_outputs_of_each_window(data) -> None:
    net = tiny_model("prefmmt", data)
    exact = relabel_rewards(net, data, H, readout="last")
    strided = relabel_rewards(net, data, H, stride=3, readout="last")
    # the window ending at a stride end gives that transition its exact reward
    ends, _ = stride_targets(data, 3)
    np.testing.assert_allclose(strided[ends], exact[ends], rtol=1e-5, atol=1e-6)
    assert not np.allclose(strided, exact)
    # every transition was written (no uninitialized values): relabel twice gives the same array
    np.testing.assert_array_equal(strided, relabel_rewards(net, data, H, stride=3, readout="last"))
    with pytest.raises(PrefMoEError, match="`last` readout only"):  # a stride names `last`, whatever the default
        relabel_rewards(net, data, H, stride=3, readout="window")


def test_stride_targets_cover_every_transition_once(data) -> None:
    ends, counts = stride_targets(data, 4)
    covered = np.concatenate([np.arange(e - c + 1, e + 1) for e, c in zip(ends, counts, strict=True)])
    np.testing.assert_array_equal(covered, np.arange(len(data)))
    assert counts.max() == 4


def test_stride_longer_than_the_window_is_refused(data) -> None:
    with pytest.raises(PrefMoEError, match="stride"):
        relabel_rewards(tiny_model("pt", data), data, H, stride=H + 1)


def test_a_dataset_of_other_dimensions_is_refused(data) -> None:
    other = make_dataset(n_episodes=2, length=5, obs_dim=4, act_dim=2)
    with pytest.raises(PrefMoEError, match="dims"):
        relabel_rewards(tiny_model("pt", data), other, H)


def test_fidelity_of_the_true_rewards_is_one_and_of_their_negation_minus_one(data) -> None:
    assert relabel_fidelity(data, data.rewards) == pytest.approx({"spearman_step": 1.0, "spearman_return": 1.0})
    assert relabel_fidelity(data, -data.rewards)["spearman_step"] == pytest.approx(-1.0)


def test_fidelity_is_none_without_informative_true_rewards(data) -> None:
    flat = data.with_rewards(np.zeros(len(data)))
    assert relabel_fidelity(flat, data.rewards) == {"spearman_step": None, "spearman_return": None}


def test_relabel_dataset_keeps_true_rewards_and_records_provenance(data) -> None:
    net = tiny_model("prefmoe", data)
    config = {"model": "prefmoe", "segment_len": H, "obs_dim": 5, "act_dim": 2, "dataset_fingerprint": "x"}
    out = relabel_dataset(net, config, data, run_dir="runs/r", batch_size=16)
    np.testing.assert_array_equal(out.infos[TRUE_REWARD], data.rewards)
    np.testing.assert_allclose(out.rewards, relabel_rewards(net, data, H, batch_size=16), rtol=1e-6)
    meta = out.metadata["relabel"]
    assert (meta["model"], meta["horizon"], meta["stride"], meta["run_dir"]) == ("prefmoe", H, 1, "runs/r")
    assert meta["dataset_fingerprint"] == data.fingerprint()
    assert meta["readout"] == type(net).default_readout  # none named: the model's own
    assert set(meta["fidelity"]) == {"spearman_step", "spearman_return", "spearman_segment"}
    assert meta["checkpoint_sha256"] is None  # no checkpoint named: a model built here
    # relabeling a relabeled file keeps the original truth, not the first model's rewards
    again = relabel_dataset(net, config, out)
    np.testing.assert_array_equal(again.infos[TRUE_REWARD], data.rewards)
    assert TRUE_REWARD not in data.infos


def test_horizon_is_the_runs_segment_length() -> None:
    assert relabel_horizon({"segment_len": 25, "model_config": {"max_timestep": 50}}) == 25
    assert relabel_horizon({"model_config": {"max_timestep": 50}}) == 50
    with pytest.raises(PrefMoEError):
        relabel_horizon({})


def test_a_relabeled_file_names_the_task_of_a_dataset_known_only_by_its_cache_file_name(data) -> None:
    import dataclasses

    net = tiny_model("mr", data)
    config = {"model": "mr", "segment_len": H, "obs_dim": 5, "act_dim": 2, "dataset_fingerprint": "x"}
    cached = dataclasses.replace(data, metadata={k: v for k, v in data.metadata.items() if k != "task"},
                                 source="/cache/button-press--f05c386d77--seed0--v0.1.0.hdf5")
    out = relabel_dataset(net, config, cached)
    assert out.metadata["task"] == "button-press"  # the policy trained on it finds its task again
