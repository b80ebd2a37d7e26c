from __future__ import annotations

import torch

from prefmoe.training.run import train_reward_model
from tests.conftest import make_dataset
from tests.training.planted import action_sum_pool


def test_a_run_results_repr_is_its_path_model_and_best_epoch_not_the_module(tmp_path) -> None:
    torch.set_num_threads(1)
    ds = make_dataset(n_episodes=6, length=30)
    result = train_reward_model(ds, action_sum_pool(ds, n_pairs=60, seg=8), model="mr", preset="smoke",
                                out=tmp_path / "run", device="cpu", train_overrides={"epochs": 1})
    text = repr(result)
    assert text.startswith(f"RunResult({tmp_path / 'run'}: mr trained, 1 epochs, best epoch 1: val loss ")
    assert "parameters)" in text and "Linear" not in text and len(text) < 200


def test_loading_a_reward_model_for_another_dataset_is_refused_naming_both_fingerprints(tmp_path) -> None:
    import pytest

    from prefmoe.errors import PrefMoEError
    from prefmoe.training.run import load_reward_model

    torch.set_num_threads(1)
    ds = make_dataset(n_episodes=6, length=30)
    train_reward_model(ds, action_sum_pool(ds, n_pairs=60, seg=8), model="mr", preset="smoke", out=tmp_path / "run",
                       device="cpu", train_overrides={"epochs": 1})
    model, config = load_reward_model(tmp_path / "run", dataset=ds)
    assert config["dataset_fingerprint"] == ds.fingerprint()
    other = make_dataset(n_episodes=6, length=30, seed=1)
    with pytest.raises(PrefMoEError, match=f"not the dataset run .* trained on \\(fingerprint {other.fingerprint()}"):
        load_reward_model(tmp_path / "run", dataset=other)
