"""Relabeling with one of the rewards a model holds (prefmoe-annotator: the population mixture, the majority's
expert or one expert)."""

from __future__ import annotations

import numpy as np
import pytest

from prefmoe.errors import PrefMoEError
from prefmoe.relabel.relabel import relabel_dataset, relabel_rewards
from tests.relabel.relabel_fixtures import H, tiny_model
from tests.relabel.test_relabel import _loop_rewards

CONFIG = {"model": "prefmoe-annotator", "segment_len": H, "obs_dim": 5, "act_dim": 2}


@pytest.mark.parametrize("readout", ["last", "window"])
@pytest.mark.parametrize("reward", ["population", "expert-1"])
def test_batched_relabel_of_the_chosen_reward_equals_the_per_transition_loop(reward: str, readout: str,
                                                                            data) -> None:
    net = tiny_model("prefmoe-annotator", data)
    net.choose_reward(reward)
    np.testing.assert_allclose(relabel_rewards(net, data, H, batch_size=7, readout=readout),
                               _loop_rewards(net, data, H, readout), rtol=1e-5, atol=1e-6)


def test_the_provenance_names_the_reward_relabeled_with_and_experts_differ(data) -> None:
    net = tiny_model("prefmoe-annotator", data)
    default = relabel_dataset(net, CONFIG, data)
    net.choose_reward("expert-2")
    chosen = relabel_dataset(net, CONFIG, data)
    assert default.metadata["relabel"]["reward"] == "population"
    assert chosen.metadata["relabel"]["reward"] == "expert-2"
    assert not np.allclose(default.rewards, chosen.rewards)


def test_a_model_with_one_reward_records_no_choice_and_refuses_one(data) -> None:
    net = tiny_model("prefmoe", data)
    assert "reward" not in relabel_dataset(net, {**CONFIG, "model": "prefmoe"}, data).metadata["relabel"]
    with pytest.raises(PrefMoEError, match="single reward"):
        net.choose_reward("expert-0")
